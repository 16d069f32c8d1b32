"""A task of one's own: a corridor for every run at once, learned by Dyna-MG(MixFS)."""

import torch

from mixfs_torch.agent import DynaAgent, DynaMG, LinearQ
from mixfs_torch.experiments.control import Setup, summary, train
from mixfs_torch.features import NGnet
from mixfs_torch.models import MixFS, RewardModel
from mixfs_torch.seeding import run_generators


class Corridor:
    """Cells 0 .. 9, every run from cell 0: 0 steps left, 1 right; cell 9 pays 1 and ends."""

    n_actions, state_dim, goal, max_steps = 2, 1, 9.0, 40

    def __init__(self, runs, dtype=torch.float64, device="cpu"):
        self.low = torch.zeros(1, dtype=dtype, device=device)
        self.high = torch.full((1,), self.goal, dtype=dtype, device=device)
        self.x = torch.zeros(runs, 1, dtype=dtype, device=device)  # [R, D]
        self.t = torch.zeros(runs, dtype=torch.long, device=device)  # steps in the episode

    def reset(self, done=None):
        done = torch.ones_like(self.t, dtype=torch.bool) if done is None else done
        self.x, self.t = self.x.masked_fill(done[:, None], 0.0), self.t.masked_fill(done, 0)
        return self.x.clone()

    def step(self, action, active):
        move = torch.where(active, 2 * action - 1, 0)[:, None]  # an inactive run stays
        self.x, self.t = (self.x + move).clamp(0.0, self.goal), self.t + active
        terminated = active & (self.x[:, 0] == self.goal)
        truncated = active & (self.t >= self.max_steps)
        return self.x.clone(), terminated.to(self.x.dtype), terminated, truncated

    def settings(self):
        return {"env": "corridor", "max_steps": self.max_steps}

    def state_dict(self):
        return {"x": self.x.clone(), "t": self.t.clone()}

    def load_state_dict(self, state):
        self.x, self.t = state["x"].clone(), state["t"].clone()


def build(cfg, device, dtype):
    """The corridor, 8 NGnet units over its box and Dyna-MG(MixFS), for every run."""
    runs, task = cfg.runs, Corridor(cfg.runs, dtype, device)
    features = NGnet.grid(runs, 8, task.low.tolist(), task.high.tolist(), dtype=dtype,
                          device=device, generators=run_generators(cfg.seed, runs, cfg.first_run))
    n, k = task.n_actions, features.n_units
    q = LinearQ(runs, n, k, cfg.alpha, cfg.gamma, cfg.tau, dtype, device)
    planner = DynaMG(runs, k, cfg.n_plan, cfg.th1, cfg.th2, cfg.gamma, cfg.alpha, dtype=dtype,
                     device=device)
    agent = DynaAgent(q, MixFS(features, n, cfg.alpha), RewardModel(features, n, cfg.alpha),
                      planner)
    return Setup(task, features, agent)


if __name__ == "__main__":
    from hydra import compose, initialize_config_dir

    from mixfs_torch.app import CONFIG_DIR

    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose("control", overrides=["runs=5", "episodes=30"])  # the agent's values
    print(summary(train(cfg, "outputs/corridor", builder=build)))
