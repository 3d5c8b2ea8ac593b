"""Start the MV6D workbench: ``python launch.py --scene 42``.

The browser workbench (viser) is built in a later issue; until it exists this script says so and
exits with status 2 instead of pretending to run.
"""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="MV6D workbench (browser app, viser).")
    parser.add_argument("--scene", type=int, default=42, help="scene id to load")
    parser.parse_args(argv)
    print(
        "The MV6D workbench is not built yet (planned: workbench/, issue 6). "
        "What works today: `mv6d --help` and `make bench`.",
        file=sys.stderr,
    )
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
