"""``python -m mixfs_torch.accuracy``: Fig. 2, model accuracy on the 1-D system (section 4)."""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from mixfs_torch.app import CONFIG_DIR, run_job


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="accuracy")
def main(cfg: DictConfig) -> float | None:
    # imported by the job, not by the process that launches a sweep's jobs (torch is slow to load)
    from mixfs_torch.experiments.accuracy import train

    metrics = run_job(cfg, train)
    return None if metrics is None else metrics["rms_mean"][-1]


if __name__ == "__main__":
    main()
