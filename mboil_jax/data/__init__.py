"""Datasets: schema, validated load/save, generation from shipped policies, selection."""

from mboil_jax.data.schema import Dataset, DatasetError, load_dataset, save_dataset
from mboil_jax.data.select import select_trajectories, episode_slices

__all__ = ["Dataset", "DatasetError", "load_dataset", "save_dataset", "select_trajectories", "episode_slices"]
