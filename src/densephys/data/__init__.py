"""densephys.data: rollout datasets (collection, loading)."""

from densephys.data.collect import DatasetMismatchError, collect, dataset_meta, finished, load_dataset, sequence_seed

__all__ = ["DatasetMismatchError", "collect", "dataset_meta", "finished", "load_dataset", "sequence_seed"]
