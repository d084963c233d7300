"""Exception types of the network lab.

Every error the lab raises on bad input or an unusable machine is a ``NetlabError``
with a one-line message naming the condition, so a command-line front end can print
``str(error)`` and exit non-zero without a traceback.
"""
from __future__ import annotations


class NetlabError(Exception):
    """Base class: an error with a one-line message fit for a command line."""


class SpecError(NetlabError, ValueError):
    """A malformed impairment spec (unknown host or key, value out of range, bad unit, ...)."""


class LabUnavailable(NetlabError):
    """This machine or user cannot run the lab (no root, no network namespaces, no TUN)."""


class LabError(NetlabError):
    """The lab could not be set up or operated (switch failed to start, host unknown, ...)."""
