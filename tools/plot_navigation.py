"""Figs. 4 and 5: learning curves of the 2-D navigation task (paper section 5).

    python tools/plot_navigation.py multirun/fig4 --out fig4.png --title "Fig. 4" --maze maze4.png

Plots the mean return per episode over runs per agent with its 95% percentile-bootstrap band and
prints a Markdown table of the area under the curve (the mean return over all episodes) and the
mean return over the last episodes, each with its interval. ``--maze`` also draws, per agent,
run 0's value function ``max_a Q(x, a)`` over the area and its greedy path from the start.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path[:0] = [str(Path(__file__).resolve().parent), str(Path(__file__).resolve().parents[1])]
import runs  # noqa: E402

LAST = 20  # episodes at the end of training that the table's last column averages
MAX_PATH = 10_000  # actions; the environment truncates long before, this only guards the loop


def moving_average(x: np.ndarray, n: int) -> np.ndarray:
    """Trailing mean over up to ``n`` episodes along the last axis (shorter at the start)."""
    if n <= 1:
        return x
    c = np.cumsum(x, axis=-1)
    c[..., n:] = c[..., n:] - c[..., :-n]
    return c / np.minimum(np.arange(1, x.shape[-1] + 1), n)


def learning_curves(agents: list[runs.Agent], smooth: int = 0) -> list[dict]:
    """Per agent: ``returns [R, E]``, the summaries of the table and the curve to draw.

    ``mean, lo, hi [E]`` are the mean over runs and its interval of the (smoothed) curves; the
    table's numbers never use the smoothing.
    """
    curves = []
    for agent in agents:
        returns = agent.stack("returns")
        r, e = returns.shape
        shown = moving_average(returns, smooth)  # smooth each run, then summarise over runs
        mean, lo, hi = runs.mean_ci(shown)
        auc = returns.mean(axis=1)  # [R]: area under the curve, per episode
        last = returns[:, -min(LAST, e):].mean(axis=1)
        curves.append({"label": agent.label, "agent": agent, "returns": returns,
                       "mean": mean, "lo": lo, "hi": hi,
                       "auc": runs.mean_ci(auc), "last": runs.mean_ci(last)})
    return curves


def table(curves: list[dict]) -> str:
    header = ["agent", "runs", "episodes", "AUC mean", "AUC 95% CI",
              f"last {LAST} mean", f"last {LAST} 95% CI"]
    rows = []
    for c in curves:
        r, e = c["returns"].shape
        last_n = min(LAST, e)
        rows.append([c["label"], str(r), str(e),
                     f"{c['auc'][0]:.4f}", f"[{c['auc'][1]:.4f}, {c['auc'][2]:.4f}]",
                     f"{c['last'][0]:.4f}" + ("" if last_n == LAST else f" (last {last_n})"),
                     f"[{c['last'][1]:.4f}, {c['last'][2]:.4f}]"])
    return runs.markdown_table(header, rows, right={1, 2, 3, 5})


def plot_curves(curves: list[dict], out: Path, title: str, smooth: int) -> None:
    runs.use_agg()
    import matplotlib.pyplot as plt

    longest = max(len(c["label"]) for c in curves)
    ncols = min(len(curves), 3 if longest <= 18 else 2 if longest <= 34 else 1)
    legend_rows = -(-len(curves) // ncols) + (2 if smooth > 1 else 1)  # entries and title
    fig, ax = plt.subplots(figsize=(7.2, 4.3 + 0.25 * legend_rows), layout="constrained")
    for c in curves:
        style = runs.agent_style(c["label"])
        r, e = c["returns"].shape
        episode = np.arange(1, e + 1)
        ax.plot(episode, c["mean"], lw=1.5, label=f"{c['label']} ({r} runs)", **style)
        ax.fill_between(episode, c["lo"], c["hi"], color=style["color"], alpha=0.2, lw=0)
    ax.set_xlim(1, max(c["returns"].shape[1] for c in curves))
    ax.set_xlabel("episode")
    ax.set_ylabel("return per episode")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    legend_title = "mean over runs, 95% bootstrap band"
    if smooth > 1:
        legend_title += f"\neach run a moving average over its last {smooth} episodes"
    # below the axes: a learning curve fills its panel somewhere, whatever the agents did
    fig.legend(title=legend_title, loc="outside lower center", ncols=ncols, fontsize=9,
               title_fontsize=9)
    fig.savefig(out, dpi=runs.DPI)
    plt.close(fig)


# --- the maze figure -------------------------------------------------------------------------

def load_final_state(job: runs.Job, run: int = 0):
    """``(theta [A, K], features)`` of one run of ``job``: its Q(x, a) = theta[a] . phi(x)."""
    import torch

    from mixfs_torch.features import NGnet

    path = job.path / "final_state.pt"
    if not path.is_file():
        raise runs.RunsError(f"{path}: missing; the maze figure needs the agents' final state")
    state = torch.load(path, weights_only=True)
    missing = {"theta", "centres", "covariances"} - set(state)
    if missing:
        raise runs.RunsError(f"{path}: no {', '.join(sorted(missing))}")
    theta = state["theta"][run].to(torch.float64)  # [A, K]
    features = NGnet(state["centres"][run:run + 1].to(torch.float64),
                     state["covariances"][run:run + 1].to(torch.float64))
    return theta, features


def q_values(theta, features, x: np.ndarray) -> np.ndarray:
    """``Q(x, a)`` for states ``x [..., D]``: ``[..., A]``."""
    import torch

    xt = torch.as_tensor(np.asarray(x, dtype=np.float64)).unsqueeze(0)  # [1, ..., D]
    with torch.no_grad():
        phi = features(xt)[0]  # [..., K]
        return (phi @ theta.T).numpy()


# the task constants that the job's env config holds beside the maze (mixfs_torch.envs.maze2d)
TASK_KEYS = ("bound", "substep", "n_substeps", "max_steps", "goal_reward", "out_reward",
             "action_cost")


def maze_task(job: runs.Job) -> dict:
    """The job's maze (``metrics["maze"]``) with the task constants of its env config."""
    maze = job.metrics.get("maze")
    if not maze:
        raise runs.RunsError(f"{job.path / 'metrics.json'}: no 'maze'")
    env_cfg = job.config.get("env") or {}
    return {**{k: env_cfg[k] for k in TASK_KEYS if k in env_cfg}, **maze}


def maze_env(task: dict):
    """The reference environment on a job's maze (``maze_task``)."""
    try:
        from mixfs_torch.envs.maze2d import Maze2DEnv
    except ImportError as e:
        raise runs.RunsError("the maze figure rolls out the greedy path in "
                             "mixfs_torch.envs.maze2d.Maze2DEnv, which cannot be imported: "
                             f"{e}") from e
    return Maze2DEnv(walls=[list(w) for w in task["walls"]], start=tuple(task["start"]),
                     goal=tuple(task["goal"]), goal_radius=float(task["goal_radius"]),
                     **{k: task[k] for k in TASK_KEYS if k in task})


def greedy_path(theta, features, maze: dict, env_factory=None) -> tuple[np.ndarray, str]:
    """Roll out ``argmax_a Q(x, a)`` from the start: positions ``[T + 1, D]`` and how it ended.

    ``env_factory(maze)`` builds the environment (default: ``maze_env``).
    """
    env = (env_factory or maze_env)(maze)
    obs, _ = env.reset(seed=0)
    path = [np.asarray(obs, dtype=np.float64)]
    terminated = truncated = False
    for _ in range(MAX_PATH):
        if terminated or truncated:
            break
        action = int(np.argmax(q_values(theta, features, path[-1])))
        obs, _, terminated, truncated, _ = env.step(action)
        path.append(np.asarray(obs, dtype=np.float64))
    env.close()
    end = path[-1]
    steps = len(path) - 1
    if np.linalg.norm(end - np.asarray(maze["goal"])) <= maze["goal_radius"]:
        how = f"reached the goal in {steps} actions"
    elif np.any(np.abs(end) > maze.get("bound", 1.0)):
        how = f"left the area after {steps} actions"
    elif truncated:
        how = f"no goal within {steps} actions"
    else:
        how = f"ended after {steps} actions"
    return np.stack(path), how


def plot_maze(curves: list[dict], out: Path, title: str, grid: int = 101,
              env_factory=None) -> None:
    """One panel per agent: run 0's ``max_a Q`` on a ``grid x grid`` map, the maze, its path."""
    runs.use_agg()
    import matplotlib.patheffects as pe
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Rectangle

    panels = []
    for c in curves:
        job = c["agent"].jobs[0]
        maze = maze_task(job)
        theta, features = load_final_state(job)
        b = float(maze.get("bound", 1.0))
        axis = np.linspace(-b, b, grid)
        xx, yy = np.meshgrid(axis, axis, indexing="xy")  # row i is x2 = axis[i]
        value = q_values(theta, features, np.stack([xx, yy], axis=-1)).max(axis=-1)
        path, how = greedy_path(theta, features, maze, env_factory)
        panels.append((c["label"], maze, b, value, path, how))

    n = len(panels)
    cols = n if n <= 4 else min(4, -(-n // 2))
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 4.0 * rows), layout="constrained",
                             squeeze=False)
    outline = [pe.Stroke(linewidth=3.2, foreground="black"), pe.Normal()]
    for ax, (label, maze, b, value, path, how) in zip(axes.flat, panels, strict=False):
        # a colour scale per panel: reward sources lift an agent's values well above the others'
        vmin, vmax = float(value.min()), float(value.max())
        if vmax - vmin < 1e-12:  # an untrained agent: a flat map still needs a colour range
            vmin, vmax = vmin - 0.5, vmax + 0.5
        image = ax.imshow(value, origin="lower", extent=(-b, b, -b, b), cmap="viridis",
                          vmin=vmin, vmax=vmax, interpolation="nearest")
        fig.colorbar(image, ax=ax, shrink=0.8, pad=0.02, label=r"$\mathrm{max}_a\,Q(x, a)$")
        for x1, y1, x2, y2 in maze["walls"]:
            ax.plot([x1, x2], [y1, y2], color="black", lw=4, solid_capstyle="round")
        ax.add_patch(Circle(maze["goal"], maze["goal_radius"], facecolor="gold", alpha=0.6,
                            edgecolor="black", lw=1.2, label="goal"))
        ax.plot(path[:, 0], path[:, 1], color="white", lw=1.8, marker=".", ms=5,
                path_effects=outline, label="greedy path")
        ax.plot(*maze["start"], marker="o", ms=8, color="white", mec="black", ls="none",
                label="start")
        ax.plot(*path[-1], marker="X", ms=10, color="tab:red", mec="black", ls="none",
                label="path's end")
        ax.add_patch(Rectangle((-b, -b), 2 * b, 2 * b, fill=False, edgecolor="black", lw=1.5))
        margin = 0.06 * b  # a path that leaves the area ends one sub-step outside it
        ax.set_xlim(-b - margin, b + margin)
        ax.set_ylim(-b - margin, b + margin)
        ax.set_aspect("equal")
        ax.set_xlabel("$x_1$")
        ax.set_ylabel("$x_2$")
        ax.set_title(f"{label}\ngreedy path: {how}", fontsize=8.5,
                     color=runs.agent_style(label)["color"])
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    axes.flat[0].legend(loc="lower left", fontsize=7, framealpha=0.8)
    fig.suptitle(title)
    fig.savefig(out, dpi=runs.DPI)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description="Figs. 4 and 5 (paper section 5): mean return per episode per agent with "
                    "95% bootstrap bands over runs; prints a Markdown table of the area under "
                    f"the curve and the mean return over the last {LAST} episodes.")
    parser.add_argument("dirs", nargs="+", metavar="MULTIRUN_DIR",
                        help="Hydra multirun directories of navigation jobs (or job directories)")
    parser.add_argument("--out", type=Path, default=Path("fig4.png"),
                        help="PNG of the learning curves (default: %(default)s)")
    parser.add_argument("--title", default="Learning curves of the navigation task",
                        help="figure title, e.g. \"Fig. 4: map wall\" (default: %(default)s)")
    parser.add_argument("--maze", type=Path, metavar="PNG",
                        help="also draw each agent's value function and greedy path (run 0) "
                             "on the maze into this PNG")
    parser.add_argument("--smooth", type=int, default=0, metavar="N",
                        help="show a trailing moving average over N episodes of each curve "
                             "(default: off; the table is never smoothed)")
    parser.add_argument("--table-only", action="store_true", help="print the table, no figures")
    args = parser.parse_args(argv)
    if args.smooth < 0:
        parser.error(f"--smooth must be >= 0, got {args.smooth}")
    runs.setup_logging()
    try:
        agents = runs.group_agents(runs.load_jobs(args.dirs, runs.NAVIGATION))
        curves = learning_curves(agents, args.smooth)
    except runs.RunsError as e:
        parser.error(str(e))
    print(table(curves))
    if args.table_only:
        return
    for out in (args.out, args.maze):
        if out is not None:
            out.parent.mkdir(parents=True, exist_ok=True)
    plot_curves(curves, args.out, args.title, args.smooth)
    runs.log.info("wrote %s", args.out)
    if args.maze is not None:
        try:
            plot_maze(curves, args.maze,
                      f"{args.title}: value function and greedy path of run 0")
        except runs.RunsError as e:
            parser.error(str(e))
        runs.log.info("wrote %s", args.maze)


if __name__ == "__main__":
    main()
