"""``geomap pretrain``: dense pretraining of a camera config's backbone and neck.

- ``geomap pretrain --config configs/camera_cpu.yaml --steps 500 --out runs/pre [--set K=V ...] [--quiet]``

Trains the image backbone, the neck and MapTRv2's PV segmentation and depth heads on the
config's synthetic samples (its rendered folder with ``data.rendered``, else built on the fly)
and writes ``OUT/backbone.pt`` and ``OUT/neck.pt`` (:func:`geomap.engine.pretrain.pretrain`);
start a run from them with ``--set model.backbone.weights=OUT/backbone.pt`` (and
``--set model.backbone.neck_weights=OUT/neck.pt``).
"""
from __future__ import annotations

import json
from pathlib import Path

from . import add_command
from ._values import int_range


def register(subparsers) -> None:
    """Add ``pretrain`` to the ``geomap`` dispatcher."""
    p = add_command(subparsers, "pretrain")
    p.add_argument("--config", required=True, help="YAML config of a camera or fusion model (see configs/)")
    p.add_argument("--steps", type=int_range(1), required=True, help="optimisation steps")
    p.add_argument("--out", required=True, help="output folder (backbone.pt, neck.pt, pretrain.json, log.jsonl)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value (repeatable), as for geomap train")
    p.add_argument("--force", action="store_true", help="replace an earlier pretraining in --out")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_pretrain)


def _pretrain(args) -> int:
    from geomap.engine.config import load_config
    from geomap.engine.pretrain import PRETRAIN_FILES, pretrain

    cfg = load_config(args.config, args.overrides)
    out = Path(args.out)
    earlier = [n for n in PRETRAIN_FILES if (out / n).exists()]
    if earlier and not args.force:
        raise ValueError(f"--out {out}: holds an earlier pretraining ({', '.join(earlier)}); replace it with "
                         f"--force or choose another folder")
    res = pretrain(cfg, steps=args.steps, out=out, progress=not args.quiet)
    res.pop("net")
    print(json.dumps({**res, "use": f"--set model.backbone.weights={res['backbone']} "
                                    f"--set model.backbone.neck_weights={res['neck']}"}, indent=1))
    return 0
