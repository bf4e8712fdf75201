"""Online mapping from a serial laser: ``objectmap live`` (see :mod:`objectmap.live.session`)."""

from objectmap.lazy import exports_of, lazy_exports

__getattr__ = lazy_exports(__name__, {
    **exports_of("objectmap.live.session", "LiveSession", "LiveStats", "LiveSummary"),
})

__all__ = ["LiveSession", "LiveStats", "LiveSummary"]
