"""``python -m mixfs_torch.accuracy``: Fig. 2, model accuracy on the 1-D system (section 4)."""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from mixfs_torch.app import run_job
from mixfs_torch.experiments.accuracy import train, validate


@hydra.main(version_base="1.3", config_path="../conf", config_name="accuracy")
def main(cfg: DictConfig) -> float:
    metrics = run_job(cfg, validate, train)
    return metrics["rms_mean"][-1]


if __name__ == "__main__":
    main()
