"""RLFF benchmark: paper mode vs fast mode on an Illum-sized 13 x 13 x 434 x 625 gray LF.

Renders the analytic toric-lens scene of ``tests/rlff_synth.py`` (background at 0.5 m, three
toric lenses and a spherical one at 0.2-0.25 m, H with view-pixel coupling), then prints

* machine load (``os.getloadavg``) before and after the timings: other processes on a
  shared machine inflate wall times, so read them together with the CPU times;
* median wall and CPU time of each mode over ``--repeats`` runs, their ratio (target: fast
  >= 8x faster than paper and < 0.5 s median wall on two cores), fast mode with one thread,
  and the median wall time of each fast-mode stage;
* accuracy of both against the closed-form ground truth (median relative error of Pz1, Pz2
  for Lambertian and refracted features, Px/Py error, theta error, recall of paper features
  by fast mode);
* a noise degradation curve (additive Gaussian noise, sigma in [0, 1] grey units; --quick:
  sigma 0.01 only).

Run: ``python benchmarks/bench_rlff.py [--repeats 3] [--quick]``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import rlff_synth as rs  # noqa: E402

from rlff.features import RLFFSet, extract_rlff  # noqa: E402
from rlff.features.estimate import make_options  # noqa: E402
from rlff.features.fast import extract_fast  # noqa: E402
from rlff.lightfield import LightField  # noqa: E402


def make_lf(n_views: int, n_rows: int, n_cols: int) -> tuple[rs.SynthScene, LightField]:
    """Illum-like geometry: 0.2 mm view baseline, 0.8 mrad pixels (~0.5 px/view at 0.5 m)."""
    scene = rs.standard_scene(extent_m=(0.45, 0.35))
    scene = rs.SynthScene(0.5, scene.lenses, extent_m=(0.45, 0.35), texel_m=0.00015,
                          texture_sigma_texels=3.0, seed=1)
    h = rs.make_h(n_views, n_rows, n_cols, baseline_m=2e-4, rad_per_px=8e-4)
    return scene, scene.render(h, n_views, n_rows, n_cols)


def accuracy(scene: rs.SynthScene, lf: LightField, r: RLFFSet) -> dict[str, float]:
    """Median errors against ground truth; features near lens rims are left out."""
    if len(r) == 0:
        return {"n": 0}
    g = scene.ground_truth(lf, r.k, r.l, margin_m=0.004)
    out: dict[str, float] = {"n": len(r)}
    rel = np.abs(np.c_[(r.pz1 - g["pz1"]) / g["pz1"], (r.pz2 - g["pz2"]) / g["pz2"]])
    dxy = np.hypot(r.px - g["px"], r.py - g["py"])
    for name, sel in (("lamb", (g["lens"] < 0) & g["clean"]),
                      ("toric", np.isin(g["lens"], [0, 1, 2]) & g["clean"])):
        out[f"{name}_n"] = int(sel.sum())
        if sel.any():
            out[f"{name}_pz_rel_med_%"] = 100 * float(np.median(rel[sel]))
            out[f"{name}_pxy_med_mm"] = 1e3 * float(np.median(dxy[sel]))
            out[f"{name}_refracted_%"] = 100 * float(r.refracted[sel].mean())
    astig = np.isin(g["lens"], [0, 1, 2]) & g["clean"]
    if astig.any():
        d = (r.theta1[astig] - g["theta1"][astig] + np.pi / 2) % np.pi - np.pi / 2
        out["toric_theta_med_deg"] = float(np.degrees(np.median(np.abs(d))))
    return out


def timed(lf: LightField, mode: str, repeats: int, **opts: object
          ) -> tuple[float, float, RLFFSet]:
    """Median wall time and median process CPU time (all threads) over ``repeats`` runs."""
    times, cpu, r = [], [], RLFFSet.empty()
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        r = extract_rlff(lf, mode=mode, **opts)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(times), statistics.median(cpu), r


def stage_times(lf: LightField, repeats: int, **opts: object) -> dict[str, float]:
    """Median wall time (s) of each fast-mode stage over ``repeats`` runs."""
    laps: dict[str, list[float]] = {}
    for _ in range(repeats):
        t: dict[str, float] = {}
        extract_fast(lf, make_options("fast", lf, **opts), t)
        for name, sec in t.items():
            laps.setdefault(name, []).append(sec)
    return {name: statistics.median(v) for name, v in laps.items()}


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.2f} (1 min) / {five:.2f} (5 min) on {os.cpu_count()} CPUs"


def recall(paper: RLFFSet, fast: RLFFSet) -> float:
    if len(paper) == 0:
        return float("nan")
    d = np.hypot(paper.k[:, None] - fast.k[None], paper.l[:, None] - fast.l[None])
    return float((d.min(axis=1) < 0.5).mean()) if len(fast) else 0.0


def fmt(d: dict[str, float]) -> str:
    return ", ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}"
                     for k, v in d.items())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--max-features", type=int, default=400)
    ap.add_argument("--quick", action="store_true", help="one paper repeat, one noise level")
    args = ap.parse_args()
    repeats = 1 if args.quick else args.repeats
    t0 = time.perf_counter()
    scene, lf = make_lf(13, 434, 625)
    print(f"rendered {lf} in {time.perf_counter() - t0:.1f} s")
    opts = {"max_features": args.max_features}
    extract_rlff(lf, **opts)  # warm-up (imports, OpenCV threads)
    print(f"before timing: {load()}")
    n_fast = max(repeats, 7)
    t_fast, c_fast, fast = timed(lf, "fast", n_fast, **opts)
    t_one, c_one, _ = timed(lf, "fast", n_fast, n_threads=1, **opts)
    stages = stage_times(lf, n_fast, **opts)
    t_paper, c_paper, paper = timed(lf, "paper", repeats, **opts)
    print(f"after timing:  {load()}")
    print(f"fast : median {t_fast:.3f} s wall, {c_fast:.3f} s CPU over {n_fast} runs "
          f"({len(fast)} RLFFs)")
    print(f"fast, n_threads=1: median {t_one:.3f} s wall, {c_one:.3f} s CPU")
    print("fast stages (median wall s): " + ", ".join(f"{k} {v:.3f}" for k, v in stages.items()))
    print(f"paper: median {t_paper:.3f} s wall, {c_paper:.3f} s CPU over {repeats} runs "
          f"({len(paper)} RLFFs)")
    print(f"speed-up paper/fast = {t_paper / t_fast:.1f}x wall, {c_paper / c_fast:.1f}x CPU "
          f"(target >= 8x); fast < 0.5 s: {'yes' if t_fast < 0.5 else 'NO'}")
    print(f"fast recall of paper features = {100 * recall(paper, fast):.1f}% (target >= 80%)")
    print("accuracy fast :", fmt(accuracy(scene, lf, fast)))
    print("accuracy paper:", fmt(accuracy(scene, lf, paper)))
    print("noise degradation (additive Gaussian sigma, data in [0, 1]):")
    rng = np.random.default_rng(0)
    for sigma in ((0.01,) if args.quick else (0.005, 0.01, 0.02)):  # sigma 0: see above
        noisy = LightField(np.clip(lf.data + rng.normal(0, sigma, lf.data.shape), 0, 1)
                           .astype(np.float32), lf.H, lf.D)
        for mode in ("fast", "paper"):
            r = extract_rlff(noisy, mode=mode, **opts)
            a = accuracy(scene, noisy, r)
            keys = ("n", "lamb_pz_rel_med_%", "toric_pz_rel_med_%", "lamb_refracted_%",
                    "toric_refracted_%")
            print(f"  sigma={sigma:<6} {mode:5s} " + fmt({k: a[k] for k in keys if k in a}))


if __name__ == "__main__":
    main()
