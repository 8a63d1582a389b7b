import importlib.util
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

if importlib.util.find_spec("cody_tools") is None:
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
