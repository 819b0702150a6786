"""The cellbot coil-driver protocol: definitions (messages.toml), message classes, codec, generators.

SPEC.md beside this file is the normative description for other implementations.
"""

from .codec import *  # noqa: F403
from .codec import __all__  # noqa: F401  (the codec's names and the generated messages')
from .messages import *  # noqa: F403  (in that __all__ already; spelled out for type checkers)
