"""PlatformIO runs `python scons.py ...`: here SCons comes from the Python environment (pip: scons)."""

import sys

from SCons.Script.Main import main

sys.exit(main())
