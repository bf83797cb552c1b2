"""The Foxglove layout shipped as ``configs/foxglove_layout.json``, built with
``foxglove-sdk``'s layout types so it stays valid for the SDK's layout version.

Panels: 3D (frame ``base``: planned path and frusta, arm pose, SfM points and poses), Image
(the preview with its calibration), Log (events and quality decisions), Plot (per-capture
quality figures) and a Table of the latest ``/quality/status``. Regenerate with
``python -m acquisition.live.layout > configs/foxglove_layout.json``.
"""

from __future__ import annotations

import json

import foxglove.layouts as fl

from acquisition.live.server import TOPIC_CALIBRATION, TOPIC_LOG, TOPIC_PLAN
from rlff import session as S


def session_layout() -> fl.Layout:
    three_d = fl.ThreeDeePanel(title="arm, plan and SfM", config=fl.ThreeDeeConfig(
        follow_tf=S.BASE_FRAME,
        topics={
            TOPIC_PLAN: fl.BaseRendererSceneUpdateTopicSettings(visible=True),
            S.TOPIC_POSE: fl.BaseRendererPoseTopicSettings(visible=True, type="axis",
                                                           axis_scale=0.05),
            S.TOPIC_SFM_POINTS: fl.BaseRendererPointCloudTopicSettings(visible=True),
            S.TOPIC_SFM_POSES: fl.BaseRendererPosesTopicSettings(visible=True, type="axis",
                                                                 axis_scale=0.03),
        }))
    image = fl.ImagePanel(title="preview", config=fl.ImageConfig(image_mode=fl.ImageModeConfig(
        image_topic=S.TOPIC_PREVIEW, calibration_topic=TOPIC_CALIBRATION)))
    log = fl.LogPanel(title="events and decisions",
                      config=fl.LogConfig(topic_to_render=TOPIC_LOG, min_log_level=1))
    plot = fl.PlotPanel(title="quality per capture", config=fl.PlotConfig(paths=[
        fl.PlotSeries(value=f"{S.TOPIC_QUALITY}.trajectory_error_mm"),
        fl.PlotSeries(value=f"{S.TOPIC_QUALITY}.reprojection_error_px"),
        fl.PlotSeries(value=f"{S.TOPIC_QUALITY}.n_features"),
        fl.PlotSeries(value=f"{S.TOPIC_QUALITY}.lag_s"),
    ], show_legend=True))
    table = fl.TablePanel(title="quality status",
                          config=fl.TableConfig(topic_path=S.TOPIC_QUALITY))
    left = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=3, content=three_d), fl.SplitItem(proportion=1, content=log)])
    right = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=image), fl.SplitItem(content=plot), fl.SplitItem(content=table)])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=left), fl.SplitItem(proportion=2, content=right)]))


def layout_json() -> str:
    return json.dumps(json.loads(session_layout().to_json()), indent=2) + "\n"


if __name__ == "__main__":
    print(layout_json(), end="")
