"""``python -m mixfs_torch.navigate``: Figs. 4 and 5, learning in the 2-D maze (section 5)."""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from mixfs_torch.app import CONFIG_DIR, run_job


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="navigate")
def main(cfg: DictConfig) -> float | None:
    # imported by the job, not by the process that launches a sweep's jobs (torch is slow to load)
    from mixfs_torch.experiments.control import summary, train

    metrics = run_job(cfg, train)
    if metrics is None:  # a sweep's job that was stopped, or never started
        return None
    print(summary(metrics))  # noqa: T201  (the app's answer to the person who ran it)
    return metrics["auc_mean"]


if __name__ == "__main__":
    main()
