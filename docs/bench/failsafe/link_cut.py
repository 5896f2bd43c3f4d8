"""The one-way receive-link cut of tests/test_failsafe_loopback.py, flown N times, with the
climb after the cut written to a JSON: python docs/bench/failsafe/link_cut.py N OUT.json.
Run from a checkout (it imports the tests' relay and rig)."""

import json
import pathlib
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parents[3]
sys.path[:0] = [str(ROOT / "tests"), str(ROOT)]

from test_failsafe_loopback import cut_one_way, wait_for  # noqa: E402

runs = []
for run in range(int(sys.argv[1])):
    gs, t_cut, _ = cut_one_way(
        pathlib.Path(tempfile.mkdtemp(prefix="link_cut")),
        lambda gs, t: wait_for(gs, lambda: gs.landed_state == 1 and not gs.armed, 40.0,
                               "landed"))
    z_cut = [float(p[2]) for t, p in gs.track if t <= t_cut][-1]
    peak = max(float(p[2]) for t, p in gs.track if t > t_cut)
    runs.append(dict(z_cut_m=z_cut, peak_m=peak, climb_m=peak - z_cut,
                     texts=[(round(t - t_cut, 2), x) for t, c, x in gs.texts if t > t_cut]))
    print(f"{run}: z at the cut {z_cut:.2f} m, peak {peak:.2f} m, climb {peak - z_cut:+.2f} m",
          flush=True)
    pathlib.Path(sys.argv[2]).write_text(json.dumps(dict(
        commit=sys.argv[3] if len(sys.argv) > 3 else None, runs=runs), indent=1))
