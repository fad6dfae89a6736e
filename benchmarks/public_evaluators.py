"""The public evaluators, run as published, for timing against ``geomap eval`` in one run.

Their files are not part of geomap and are not committed: ``benchmarks/public/`` holds verbatim
copies, made from local clones by

    python benchmarks/public_evaluators.py setup --toolkit CLONE_DIR --maptr CLONE_DIR

- ``public/toolkit/``: ``demo.py``, ``eval_config.py``, ``map_evaluator.py`` of the AP_raster
  toolkit (github.com/jiahaoLjh/MapVectorizationEvalToolkit, commit 97ac74a);
- ``public/maptr/map_utils/``: ``__init__.py``, ``mean_ap.py``, ``tpfp.py``, ``tpfp_chamfer.py`` of
  MapTR (github.com/hustvl/MapTR, ``projects/mmdet3d_plugin/datasets/map_utils``, commit a6872d8).

The files run unmodified. What this harness supplies instead of mmcv / mmdet / terminaltables, and
for today's libraries (numpy 2, shapely 2):

- ``mmcv.Config.fromfile`` (the config module's names, dicts with attribute access),
  ``mmcv.Timer``, ``mmcv.dump`` (pickle, as mmcv does for ``.pkl``), ``mmcv.utils.print_log``
  (print), ``terminaltables.AsciiTable`` (rows joined by spaces), ``mmdet``'s ``bbox_overlaps``
  (imported by ``tpfp.py``, unused by the Chamfer path);
- ``np.float = float`` (removed in numpy 1.24, used by the toolkit's accumulation);
- shapely 2's ``STRtree.query`` returns indices where MapTR (shapely 1.8) expects the
  geometries: a subclass returns the geometries themselves (same objects, so ``id`` lookups hold).

The toolkit runs as its ``demo.py`` (single process: it reads ``./sample_data.json`` and writes
``./eval_results.json``, so it runs in a temporary folder with a link to the frames file).
MapTR's evaluation is driven by ``NuScenesMapDataset._evaluate_single``, a dataset method that
needs mmdet3d: :func:`maptr_evaluate` repeats its steps (``json.load`` of both files,
``format_res_gt_by_classes``, ``eval_map`` at 0.5 / 1.0 / 1.5 m, means over thresholds), with
``nproc`` processes (default 2).

    PYTHONPATH=benchmarks/public/toolkit python benchmarks/public_evaluators.py toolkit FRAMES.json OUT.json
    PYTHONPATH=benchmarks/public/maptr python benchmarks/public_evaluators.py maptr PRED.json GT.json OUT.json
"""
from __future__ import annotations

import argparse
import json
import os
import pickle
import shutil
import sys
import tempfile
import time
import types
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
PUBLIC = HERE / "public"
TOOLKIT_FILES = ("demo.py", "eval_config.py", "map_evaluator.py")
MAPTR_DIR = "projects/mmdet3d_plugin/datasets/map_utils"
MAPTR_FILES = ("__init__.py", "mean_ap.py", "tpfp.py", "tpfp_chamfer.py")
MAPTR_CLASSES = ("divider", "ped_crossing", "boundary")


def available() -> bool:
    """True when the copies of both public evaluators are in ``benchmarks/public``."""
    return all((PUBLIC / "toolkit" / f).is_file() for f in TOOLKIT_FILES) and \
        all((PUBLIC / "maptr" / "map_utils" / f).is_file() for f in MAPTR_FILES)


def _copy(clone, path, dest):
    src = Path(clone) / path
    if src.is_file():
        shutil.copyfile(src, dest)
    else:  # a bare clone: the file at its HEAD
        import subprocess

        dest.write_bytes(subprocess.run(["git", "--git-dir", str(clone), "show", f"HEAD:{path}"],
                                        check=True, capture_output=True).stdout)


def setup(toolkit_clone, maptr_clone) -> None:
    """Copy the public files from local clones (work trees or bare; no download)."""
    (PUBLIC / "toolkit").mkdir(parents=True, exist_ok=True)
    (PUBLIC / "maptr" / "map_utils").mkdir(parents=True, exist_ok=True)
    for f in TOOLKIT_FILES:
        _copy(toolkit_clone, f, PUBLIC / "toolkit" / f)
    for f in MAPTR_FILES:
        _copy(maptr_clone, f"{MAPTR_DIR}/{f}", PUBLIC / "maptr" / "map_utils" / f)


# ---------------------------------------------------------------------------------------------
# stand-ins for mmcv / mmdet / terminaltables, and shims for numpy 2 / shapely 2
# ---------------------------------------------------------------------------------------------
class _AttrDict(dict):
    def __getattr__(self, k):
        try:
            return self[k]
        except KeyError:
            raise AttributeError(k) from None


class _Config:
    @staticmethod
    def fromfile(path):
        ns: dict = {}
        exec(compile(Path(path).read_text(), str(path), "exec"), ns)
        return _AttrDict({k: _AttrDict(v) if isinstance(v, dict) else v for k, v in ns.items()
                          if not k.startswith("__")})


class _Timer:
    def __init__(self):
        self._t0 = self._last = time.perf_counter()

    def since_start(self):
        return time.perf_counter() - self._t0

    def since_last_check(self):
        now, last = time.perf_counter(), self._last
        self._last = now
        return now - last


def _dump(obj, path):
    with open(path, "wb") as fh:
        pickle.dump(obj, fh)


class _AsciiTable:
    def __init__(self, rows):
        self.table = "\n".join(" ".join(str(c) for c in r) for r in rows)


def _install_stand_ins():
    np.float = float  # removed in numpy 1.24; the toolkit's accumulation uses it
    mmcv = types.ModuleType("mmcv")
    mmcv.Config, mmcv.Timer, mmcv.dump = _Config, _Timer, _dump
    mmcv.utils = types.ModuleType("mmcv.utils")
    mmcv.utils.print_log = lambda msg, logger=None: print(msg)
    tt = types.ModuleType("terminaltables")
    tt.AsciiTable = _AsciiTable
    mods = {"mmcv": mmcv, "mmcv.utils": mmcv.utils, "terminaltables": tt}
    for name in ("mmdet", "mmdet.core", "mmdet.core.evaluation", "mmdet.core.evaluation.bbox_overlaps"):
        mods[name] = types.ModuleType(name)
    mods["mmdet.core.evaluation.bbox_overlaps"].bbox_overlaps = None
    sys.modules.update(mods)


def _shapely18_strtree():
    import shapely

    class STRtree(shapely.STRtree):  # shapely 1.8 semantics: query returns the geometries
        def query(self, geometry, *args, **kwargs):
            return self.geometries.take(super().query(geometry, *args, **kwargs)).tolist()

    return STRtree


# ---------------------------------------------------------------------------------------------
def _import(name, folder):
    """Import a module of the public copies (their folder must be on ``PYTHONPATH``)."""
    import importlib

    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as e:
        if e.name != name:
            raise
        raise SystemExit(f"{name}: not importable; run with PYTHONPATH={folder} (see 'setup')") from None


def toolkit_evaluate(frames_json, out_json) -> None:
    """Run the toolkit's ``demo.py`` on a toolkit frames file; its results go to ``out_json``."""
    _install_stand_ins()
    demo = _import("demo", PUBLIC / "toolkit")

    with tempfile.TemporaryDirectory() as tmp:
        os.symlink(Path(frames_json).resolve(), Path(tmp) / "sample_data.json")
        cwd = os.getcwd()
        os.chdir(tmp)
        argv = sys.argv
        try:
            sys.argv = ["demo.py", "--cfg", str(PUBLIC / "toolkit" / "eval_config.py")]
            demo.main()
        finally:
            sys.argv = argv
            os.chdir(cwd)
        shutil.move(str(Path(tmp) / "eval_results.json"), out_json)


def maptr_evaluate(pred_json, gt_json, out_json, nproc: int = 2) -> dict:
    """MapTR's ``_evaluate_single`` (metric 'chamfer') on its submission and ground-truth files."""
    _install_stand_ins()
    mean_ap = _import("map_utils.mean_ap", PUBLIC / "maptr")
    tpfp_chamfer = _import("map_utils.tpfp_chamfer", PUBLIC / "maptr")

    tpfp_chamfer.STRtree = _shapely18_strtree()
    with open(pred_json) as f:
        pred_results = json.load(f)
    gen_results = pred_results["results"]
    with open(gt_json) as f:
        gt_anns = json.load(f)
    annotations = gt_anns["GTs"]
    cls_gens, cls_gts = mean_ap.format_res_gt_by_classes(
        str(Path(out_json).resolve()), gen_results, annotations, cls_names=MAPTR_CLASSES,
        num_pred_pts_per_instance=20, eval_use_same_gt_sample_num_flag=True,
        pc_range=[-15.0, -30.0, -2.0, 15.0, 30.0, 2.0], nproc=nproc)
    thresholds = [0.5, 1.0, 1.5]
    cls_aps = np.zeros((len(thresholds), len(MAPTR_CLASSES)))
    for i, thr in enumerate(thresholds):
        _, cls_ap = mean_ap.eval_map(gen_results, annotations, cls_gens, cls_gts, threshold=thr,
                                     cls_names=MAPTR_CLASSES, logger=None, num_pred_pts_per_instance=20,
                                     pc_range=[-15.0, -30.0, -2.0, 15.0, 30.0, 2.0], metric="chamfer", nproc=nproc)
        for j in range(len(MAPTR_CLASSES)):
            cls_aps[i, j] = cls_ap[j]["ap"]
    detail = {f"{name}": float(cls_aps.mean(0)[i]) for i, name in enumerate(MAPTR_CLASSES)}
    for i, name in enumerate(MAPTR_CLASSES):
        for j, thr in enumerate(thresholds):
            detail[f"{name}@{thr}"] = float(cls_aps[j][i])
    detail["mAP"] = float(cls_aps.mean(0).mean())
    with open(out_json, "w") as f:
        json.dump(detail, f)
    return detail


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("setup", help="copy the public files from local clones")
    s.add_argument("--toolkit", required=True)
    s.add_argument("--maptr", required=True)
    t = sub.add_parser("toolkit", help="AP_raster toolkit demo.py on FRAMES.json")
    t.add_argument("frames")
    t.add_argument("out")
    m = sub.add_parser("maptr", help="MapTR's Chamfer evaluation on its two files")
    m.add_argument("pred")
    m.add_argument("gt")
    m.add_argument("out")
    m.add_argument("--nproc", type=int, default=2)
    args = ap.parse_args(argv)
    if args.cmd == "setup":
        setup(args.toolkit, args.maptr)
    elif args.cmd == "toolkit":
        toolkit_evaluate(args.frames, args.out)
    else:
        maptr_evaluate(args.pred, args.gt, args.out, args.nproc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
