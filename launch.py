"""Start the MV6D workbench: ``python launch.py --scene 42``, then open the printed URL.

``python launch.py --help`` lists the options; ``--export out.png`` renders offscreen and exits.
The logic lives in ``workbench/launcher.py``.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # run from anywhere, installed or not

from workbench.launcher import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())
