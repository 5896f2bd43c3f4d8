"""Touch-downs the flight controller detected before the operator's landing, per recording.

python docs/bench/soft_touchdown/scan.py OUT.json DIR [DIR ...]

Each DIR holds the MCAP recordings of one loop-back set (sitl/run.py --set
recording.dir=DIR). A "Landing detected" line in the service's /kinojgm/log before its
"land (MAVLink ...)" line is a touch-down in flight. Before 23da3ef the SITL counted a
soft one (under 1 m/s, near level) as a landing, not as a ground contact.
"""

from __future__ import annotations

import glob
import json
import sys

from mcap.reader import make_reader


def touchdowns_before_landing(path: str) -> int:
    n = 0
    with open(path, "rb") as fh:
        for _, _, m in make_reader(fh).iter_messages(topics=["/kinojgm/log"]):
            text = json.loads(m.data)["text"]
            if text.startswith("land (MAVLink") or text.startswith("landing (operator)"):
                break
            n += "Landing detected" in text
    return n


if __name__ == "__main__":
    out = {d: [touchdowns_before_landing(p) for p in sorted(glob.glob(d + "/*.mcap"))]
           for d in sys.argv[2:]}
    for d, counts in out.items():
        print(d, counts)
    with open(sys.argv[1], "w") as fh:
        json.dump(out, fh, indent=1)
