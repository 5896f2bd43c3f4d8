"""`kinojgm-onboard`: the service's command line."""

from __future__ import annotations

import argparse
import sys
from typing import Optional, Sequence

from kinojgm_onboard.config import ServiceConfig, load_service_config
from kinojgm_onboard.settings import ConfigError, render_yaml

DEFAULT_HEADER = """kinojgm-onboard service settings: every key, with its default.
Units are SI; frames ENU (world) and FLU (body).
Regenerate with: kinojgm-onboard default-config > config/default.yaml
"""


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="kinojgm-onboard", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    check = sub.add_parser("check-config", help="validate a config file and exit")
    check.add_argument("file")
    sub.add_parser("default-config", help="print every setting with its default and its doc")
    args = parser.parse_args(argv)
    if args.command == "check-config":
        try:
            load_service_config(args.file)
        except ConfigError as exc:
            print(f"kinojgm-onboard: config error: {exc}", file=sys.stderr)
            return 2
        print(f"{args.file}: OK")
        return 0
    print(render_yaml(ServiceConfig(), DEFAULT_HEADER), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
