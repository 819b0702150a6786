"""The cellbot coil-driver protocol: definitions (messages.toml), codec, C header generator.

SPEC.md beside this file is the normative description for other implementations.
"""

from .codec import *  # noqa: F401,F403
from .codec import __all__  # noqa: F401
