"""One exception tree for the whole rig.

Every error the user can cause is a :class:`HilError`; the CLIs print ``str(err)`` as one line and exit
non-zero. Each subclass also inherits the matching builtin, so callers can catch either::

    HilError(Exception)
    ├── ConfigError(HilError, ValueError)      bad YAML, unknown scenario/controller, bad value
    ├── DbcError(HilError, ValueError)         DBC missing a message/signal, encode out of range
    ├── BusError(HilError, OSError)            bus cannot be opened or used (e.g. vcan0 missing)
    ├── LogError(HilError, ValueError)         unreadable or truncated CAN log (file and line)
    ├── RecordingError(HilError, OSError)      recording cannot be written or read
    └── PeerLostError(HilError, TimeoutError)  the other daemon went silent (lock-step)
"""

from __future__ import annotations


class HilError(Exception):
    """Root of every error the rig reports to the user."""


class ConfigError(HilError, ValueError):
    """A configuration file, scenario or name is invalid."""


class DbcError(HilError, ValueError):
    """The DBC lacks something the rig needs, or a value does not fit its signal."""


class BusError(HilError, OSError):
    """A CAN bus cannot be opened or used."""


class LogError(HilError, ValueError):
    """A CAN log cannot be read."""


class RecordingError(HilError, OSError):
    """A recording cannot be written or read."""


class PeerLostError(HilError, TimeoutError):
    """The peer daemon stopped answering."""
