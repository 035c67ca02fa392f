"""The margins report of `npgmv-robotics analyze` (npgmv_robotics.analysis.closed_loop) as a
table and as a figure."""

from __future__ import annotations

import numpy as np

__all__ = ["format_table", "plot_margins"]


def _interval(m) -> str:
    return "unstable" if m is None else f"[{m[0]:.3g}, {m[1]:.3g}]"


def format_table(report: dict) -> str:
    lines = [
        f"{report['robot']}: Ts = {report['ts']:g} s, plant delay {report['plant_delay']} "
        f"samples (the controller models {report['controller_delay']}); worst over "
        f"{len(report['poses'])} poses",
        f"{'controller':>16s} {'N':>3s} {'pole radius':>11s} {'delay margin':>12s} "
        f"{'inertia margin (alpha on H^-1)':>30s}  worst pose",
    ]
    for row in report["controllers"]:
        n = "-" if row["horizon"] is None else str(row["horizon"])
        dm = row.get("delay_margin")
        dm_text = "unstable" if dm is None else f"{dm} samples"
        lines.append(
            f"{row['controller']:>16s} {n:>3s} {row['worst_radius']:11.4f} "
            f"{dm_text:>12s} {_interval(row.get('inertia_margin')):>30s}  "
            f"{row['worst_pose']}"
            + ("" if row["stable"] else f" (mode: {', '.join(row['mode_joints'])})")
        )
    for row in report["controllers"]:
        if row.get("solve_path"):
            c = row["fused_channels"]
            linear = (
                f"linear part fused and built per joint ({c} identical channels)"
                if c and c > 1
                else "linear part fused as one dense product"
            )
            lines.append(f"online step of {row['controller']}: {row['solve_path']}; {linear}")
    return "\n".join(lines)


def plot_margins(report: dict, path: str) -> None:
    """The closed-loop poles at each controller's worst pose in the unit circle, and the pole
    radius and delay margin at every pose analysed."""
    from npgmv_robotics.app.report import new_figure  # no pyplot, no backend switched

    fig = new_figure(figsize=(15, 4.8))
    axes = fig.subplots(1, 3)
    circle = np.linspace(0, 2 * np.pi, 400)
    axes[0].plot(np.cos(circle), np.sin(circle), "k-", lw=0.8)
    markers = ["o", "x", "+", "s"]
    for i, row in enumerate(report["controllers"]):
        poles = np.array(row["poles_at_worst"])
        label = row["controller"] + ("" if row["horizon"] is None else f" N={row['horizon']}")
        axes[0].plot(
            poles[:, 0],
            poles[:, 1],
            markers[i % 4],
            ms=5,
            mfc="none",
            label=f"{label} ({row['worst_pose']})",
        )
        radius = [p["radius"] for p in row["per_pose"]]
        axes[1].plot(radius, markers[i % 4] + "-", label=label)
        if "delay_margin" in row["per_pose"][0]:
            dm = [
                np.nan if p["delay_margin"] is None else p["delay_margin"] for p in row["per_pose"]
            ]
            axes[2].plot(dm, markers[i % 4] + "-", label=label)
    axes[0].set_aspect("equal")
    axes[0].set_title("closed-loop poles at the worst pose")
    axes[0].legend(fontsize=7, loc="lower left")
    axes[1].axhline(1.0, color="r", lw=0.8)
    axes[1].set_title("pole radius per pose (< 1: stable)")
    axes[2].set_title("delay margin per pose [samples]")
    for ax in axes[1:]:
        ax.set_xticks(range(len(report["poses"])))
        ax.set_xticklabels(report["poses"], rotation=70, fontsize=6)
        ax.legend(fontsize=7)
    fig.suptitle(f"{report['robot']}: closed-loop margins (plant delay {report['plant_delay']})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
