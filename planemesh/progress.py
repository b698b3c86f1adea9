"""The one progress helper of both packages: a tqdm bar when enabled and installed, a no-op otherwise."""

from __future__ import annotations

__all__ = ["progress_bar"]


class _NoBar:
    """The silent stand-in: the methods of a tqdm bar that callers use."""

    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass

    total = 0

    def refresh(self) -> None:
        pass

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None:
        pass


def progress_bar(*, enabled: bool, total: int, desc: str, unit: str = "patch"):
    """A tqdm bar writing to stderr, or a silent stand-in with the same methods."""
    if not enabled:
        return _NoBar()
    try:
        from tqdm.auto import tqdm
    except ImportError:  # tqdm is a core dependency, but stay quiet if it was removed
        return _NoBar()
    # disable=None: silent when stderr is not a terminal (logs, CI)
    return tqdm(total=total, desc=desc, unit=unit, leave=False, dynamic_ncols=True, disable=None)
