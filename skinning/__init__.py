"""mocapskin's library: motion-capture parsing, kinematics, skin binding and skinning.

The library never prints and never imports click; the command line lives in ``cli/``.
Data flows one way, parse -> bind -> skin -> export, each stage a pure function of the plain
data types in :mod:`skinning.types`.
"""

from skinning.errors import MocapskinError, ParseError

__all__ = ["MocapskinError", "ParseError"]
