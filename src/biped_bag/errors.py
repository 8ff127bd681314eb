"""Typed errors of the bag recorder, reader and player.

Every error subclasses a built-in exception (so callers may catch ``FileNotFoundError`` or
``ValueError``) and its message names the file or topic concerned and says how to fix the problem.
"""

from __future__ import annotations


class BagNotFoundError(FileNotFoundError):
    """A bag directory, its ``metadata.yaml`` or its ``.mcap`` file does not exist."""


class BagIncompleteError(FileNotFoundError):
    """The bag was not finalized (the recorder was killed): no ``metadata.yaml`` or no MCAP summary.

    The fix is always the same: ``biped-bag recover BAG``.
    """


class BagFormatError(ValueError):
    """A bag file exists but cannot be parsed (bad YAML, not an MCAP file, inconsistent metadata)."""


class BagExistsError(FileExistsError):
    """The output directory of a recording already exists and is not empty."""


class MessageTypeError(LookupError):
    """A ROS message type cannot be imported or its ``.msg`` definition cannot be found."""


class BagArgumentError(ValueError):
    """A command-line or API argument of the recorder or player is invalid (e.g. ``rate <= 0``)."""
