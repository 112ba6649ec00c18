"""Plots like the paper's figures (matplotlib, headless Agg backend, imported lazily)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sandbox.control.metrics import column


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_forcemap(
    fmap: Any,
    magnets_x_m: Sequence[float] | np.ndarray,
    housing_half_m: float,
    path: Path,
    title: str = "",
) -> None:
    """Contour of |F| (log scale) like Fig 7d, magnets drawn, zero-force points marked."""
    plt = _plt()
    from matplotlib.patches import Rectangle

    fx, fy = fmap.f_n[..., 0], fmap.f_n[..., 1]
    mag = np.hypot(fx, fy)
    fig, ax = plt.subplots(figsize=(10, 3.6), dpi=120)
    lv = np.log10(np.maximum(mag, 1e-15))
    cs = ax.contourf(fmap.x_m * 100, fmap.y_m * 1000, lv, levels=30, cmap="viridis")
    cb = fig.colorbar(cs, ax=ax, pad=0.01)
    cb.set_label("log10 |F| (N)")
    step = max(1, len(fmap.x_m) // 30)
    ys = max(1, len(fmap.y_m) // 8)
    X, Y = np.meshgrid(fmap.x_m[::step] * 100, fmap.y_m[::ys] * 1000)
    u, v = fx[::ys, ::step], fy[::ys, ::step]
    n = np.hypot(u, v) + 1e-30
    ax.quiver(X, Y, u / n, v / n, color="w", alpha=0.6, scale=40, width=0.002)
    for xm in magnets_x_m:
        ax.add_patch(
            Rectangle(
                ((xm - housing_half_m) * 100, -housing_half_m * 1000),
                2 * housing_half_m * 100,
                2 * housing_half_m * 1000,
                color="firebrick",
                alpha=0.8,
                clip_on=True,
            )
        )
    for x0, stable in fmap.zeros:
        style = (dict(marker="*", ms=16, color="gold", mec="k") if stable
                 else dict(marker="x", ms=10, color="red", mew=2))
        kind = "stable" if stable else "unstable"
        ax.plot(x0 * 100, 0, **style, label=f"{kind} zero-force point x = {x0 * 100:.2f} cm")
    xs = [
        fmap.x_m[0],
        fmap.x_m[-1],
        *(x + s * housing_half_m for x in magnets_x_m for s in (-1, 1)),
    ]
    ax.set_xlim(min(xs) * 100, max(xs) * 100)
    ax.set_ylim(fmap.y_m[0] * 1000, fmap.y_m[-1] * 1000)
    ax.set_xlabel("x along the channel (cm)")
    ax.set_ylabel("y across (mm)")
    ax.set_title(title or "|F| on the marble")
    if fmap.zeros:
        ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_run(
    rows: Sequence[dict[str, Any]],
    controlled: Sequence[int],
    n_marbles: int,
    out_dir: Path,
    title: str,
    events: Sequence[Any] = (),
) -> list[Path]:
    """Position against desired (Fig 5b...) and actuators against time (Fig 5c...)."""
    plt = _plt()
    t = column(rows, "t_s")
    paths = []
    fig, ax = plt.subplots(figsize=(8, 4), dpi=120)
    colors = ["C0", "C1", "C2", "C3"]
    for i in range(n_marbles):
        key = f"x{i}_true_m" if np.isfinite(column(rows, f"x{i}_true_m")).any() else f"x{i}_meas_m"
        lab = f"marble {i}" + (" (controlled)" if i in controlled else "")
        ax.plot(t, column(rows, key) * 100, color=colors[i % 4], lw=1.5, label=lab)
    for i in controlled:
        ax.plot(
            t, column(rows, f"xd{i}_m") * 100, "--", color=colors[i % 4], lw=1.2,
            label=f"desired {i}"
        )
    last_label = -1e9
    for e in events:
        if e.t_s - last_label < 1.0:
            continue  # a burst of attach/detach bounces gets one label
        if getattr(e, "kind", "") in (
            "attach",
            "detach",
            "penetrate",
            "captured",
            "extraction_complete",
            "contact",
        ):
            ax.axvline(e.t_s, color="grey", lw=0.8, ls=":")
            ax.text(e.t_s, ax.get_ylim()[1], e.kind, rotation=90, va="top", fontsize=7)
            last_label = e.t_s
    ax.set_xlabel("t (s)")
    ax.set_ylabel("x (cm)")
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    p = out_dir / "position.png"
    fig.savefig(p)
    plt.close(fig)
    paths.append(p)

    keys = [k for k in rows[0] if k.startswith("cmd_")] if rows else []
    fig, axes = plt.subplots(
        len(keys), 1, figsize=(8, 2.4 * max(len(keys), 1)), dpi=120, sharex=True, squeeze=False
    )
    for ax, k in zip(axes[:, 0], keys, strict=False):
        name = k[4:]
        ax.plot(t, column(rows, k), lw=1.2, label="commanded")
        if f"act_{name}" in rows[0]:
            ax.plot(t, column(rows, f"act_{name}"), lw=1.0, alpha=0.7, label="actual")
        unit = "A" if name.endswith("_a") else "deg"
        ax.set_ylabel(f"{name.rsplit('_', 1)[0].replace('_', ' ')} ({unit})")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[-1, 0].set_xlabel("t (s)")
    axes[0, 0].set_title(title + ": actuators")
    fig.tight_layout()
    p = out_dir / "actuators.png"
    fig.savefig(p)
    plt.close(fig)
    paths.append(p)
    return paths


def plot_compare(table: Sequence[dict[str, Any]], path: Path) -> None:
    """MAE and energy of Setups 1-3 against the period of the sine (Supplementary Note 3)."""
    plt = _plt()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.8), dpi=120)
    for setup in sorted({r["setup"] for r in table}):
        rs = sorted((r for r in table if r["setup"] == setup), key=lambda r: r["period_s"])
        per = [r["period_s"] for r in rs]
        a1.plot(per, [r["mae_mm"] for r in rs], "o-", label=f"Setup {setup}")
        a2.plot(per, [r["energy_j"] for r in rs], "o-", label=f"Setup {setup}")
    for a, lab in ((a1, "MAE (mm)"), (a2, "energy (J)")):
        a.set_xscale("log")
        a.set_xlabel("period of the sine (s)")
        a.set_ylabel(lab)
        a.grid(alpha=0.3, which="both")
        a.legend()
    a2.set_yscale("log")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
