"""The subcommands of ``rlff-capture``: one module each, with ``COMMAND``, ``add_parser(sub)``
and ``run(args) -> exit code``; :mod:`acquisition.cli` discovers them."""
