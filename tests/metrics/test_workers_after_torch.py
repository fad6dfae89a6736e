"""``workers > 1`` must not deadlock in a process whose torch thread pool is already running.

A plain ``fork`` of such a process hung in the child's first ``torch.searchsorted``. The check
runs in a subprocess with a timeout, so a regression fails instead of hanging the suite.
"""
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent("""
    import torch
    torch.set_num_threads(2)
    a = torch.sort(torch.rand(200_000)).values
    torch.searchsorted(a, torch.rand(200_000))          # start the intra-op thread pool
    from geomap.data import MapElement, MapFrame
    from geomap.metrics import ap_chamfer, ap_raster
    frames = [MapFrame(gt=[MapElement(0, [[-5, -20 + k], [-5, 20]])],
                       dt=[MapElement(0, [[-5.2, -20 + k], [-5.2, 20]], score=0.9)]) for k in range(40)]
    one_c, two_c = ap_chamfer(frames), ap_chamfer(frames, workers=2)
    one_r, two_r = ap_raster(frames), ap_raster(frames, workers=2)
    assert one_c == two_c and one_r == two_r, (one_c, two_c)
    print("OK", one_c["divider"], one_r["line"]["AP,0.25:0.50,divider,100"])
""")


def test_workers_after_torch_threads_started():
    res = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=180)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.startswith("OK 1.0 "), res.stdout
