"""Experiments as plain functions ``train(cfg) -> metrics`` that the Hydra apps and tests call."""
