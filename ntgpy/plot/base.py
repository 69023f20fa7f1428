"""What the plots of :mod:`ntgpy.plot` share: matplotlib (imported on first use), panels,
rows and labels, bound lines and fallback marks."""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from ..results import FALLBACK_REASONS

__all__ = ["FALLBACK_STYLE", "pyplot", "panels", "rows_to_draw", "row_labels", "draw_bounds",
           "fallback_line", "mark_fallbacks"]

#: Marker and colour of a fallback, by reason.
FALLBACK_STYLE = dict(zip(FALLBACK_REASONS, (("X", "tab:red"), ("v", "tab:purple"),
                                             ("s", "tab:orange"), ("D", "tab:brown"),
                                             ("^", "tab:pink"))))


def pyplot():
    """``matplotlib.pyplot``, or an ImportError that names the ``plot`` extra."""
    try:
        import matplotlib.pyplot as plt
    except ImportError as exc:  # the `plot` extra
        raise ImportError("ntgpy.plot needs matplotlib: pip install ntgpy[plot]") from exc
    return plt


def panels(names: Sequence[str], axes: Mapping | None,
           figsize: tuple[float, float] | None) -> tuple[Any, dict]:
    """``(figure, {name: Axes})``: the given axes, or a new figure with one row per panel."""
    if axes is not None:
        if not isinstance(axes, Mapping) or not axes:
            raise TypeError(f"axes must be a non-empty dict {{panel name: Axes}}, got {axes!r}")
        unknown = set(axes) - set(names)
        if unknown:
            raise ValueError(f"axes has unknown panel name(s) {sorted(unknown)}; known: "
                             f"{list(names)}")
        axd = dict(axes)
        return next(iter(axd.values())).figure, axd
    plt = pyplot()
    fig = plt.figure(figsize=figsize or (8.0, 2.4 * len(names) + 0.4), layout="constrained")
    ax = fig.subplots(len(names), 1, sharex=True, squeeze=False)[:, 0]
    for a in ax[:-1]:
        a.tick_params(labelbottom=False)
    ax[-1].set_xlabel("time (s)")
    return fig, dict(zip(names, ax))


def rows_to_draw(name: str, rows: Sequence[int] | None, n: int) -> list[int]:
    """The row indices to draw (default all ``n``), checked; ``name`` is the argument's."""
    if rows is None:
        return list(range(n))
    rows = [int(r) for r in np.atleast_1d(rows)]
    if any(not 0 <= r < n for r in rows):
        raise ValueError(f"{name} must be indices in [0, {n}), got {rows}")
    return rows


def row_labels(name: str, labels: Sequence[str] | None, rows: Sequence[int],
               default: str) -> list[str]:
    """One label per drawn row (default ``$<default>_r$``), checked."""
    if labels is None:
        return [f"${default}_{{{r}}}$" for r in rows]
    labels = list(labels)
    if len(labels) != len(rows):
        raise ValueError(f"{name} must have one label per drawn row ({len(rows)}), got "
                         f"{len(labels)}")
    return labels


def draw_bounds(ax: Any, t: np.ndarray, bounds: Mapping, rows: Sequence[int],
                colors: Sequence[str]) -> None:
    """Dashed bound lines; one black line for a constant value several rows share."""
    shared = {}
    for r, col in zip(rows, colors):
        if r not in bounds:
            continue
        for b in bounds[r]:
            b = np.broadcast_to(np.asarray(b, dtype=float), np.shape(t))
            if not np.any(np.isfinite(b)):
                continue
            key = float(b[0]) if np.all(b == b[0]) else None
            if key is not None:
                shared.setdefault(key, []).append(col)
                continue
            ax.plot(t, np.where(np.isfinite(b), b, np.nan), ls="--", lw=0.8, color=col,
                    gid="bound")
    for value, cols in shared.items():
        ax.axhline(value, ls=":" if len(cols) > 1 else "--", lw=0.8,
                   color="k" if len(cols) > 1 else cols[0], gid="bound")


def fallback_line(ax: Any, t: float, reason: str | None) -> None:
    """A vertical line at ``t``, coloured by the fallback's reason."""
    ax.axvline(t, color=FALLBACK_STYLE.get(reason, ("", "k"))[1], lw=0.8, alpha=0.5,
               gid="fallback")


def mark_fallbacks(ax: Any, updates: Sequence) -> None:
    """A vertical line at every update where the controller (or an agent) fell back."""
    for u in updates:
        reasons = ({a.fallback_reason for a in u.agents if a.fallback} if u.agents
                   else {u.fallback_reason} if u.fallback else set())
        for reason in sorted(reasons, key=str):
            fallback_line(ax, u.t, reason)
