"""Run MODULE of the densephys found under SRC_DIR, not the editable install.

    python scripts/speed_ab/run_module.py SRC_DIR MODULE [args...]
"""

import runpy
import sys

src, mod = sys.argv[1], sys.argv[2]
sys.meta_path = [f for f in sys.meta_path if "editable" not in type(f).__module__.lower()]
sys.path.insert(0, src)
import densephys  # noqa: E402

if not densephys.__file__.startswith(src):
    sys.exit(f"densephys was imported from {densephys.__file__}, not from {src}")
sys.argv = [mod] + sys.argv[3:]
runpy.run_module(mod, run_name="__main__", alter_sys=True)
