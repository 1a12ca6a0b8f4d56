"""``python -m uqd_algos.cli``: the ``uqd`` executable."""

from uqd_algos.cli.entry import console

raise SystemExit(console())
