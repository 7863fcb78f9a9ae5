"""densephys.data: rollout datasets (collection, integrity, loading)."""

from densephys.data.collect import DatasetMismatchError, collect, dataset_meta, finished, load_dataset, sequence_seed
from densephys.data.integrity import DatasetDamagedError, verify_dataset

__all__ = ["DatasetMismatchError", "DatasetDamagedError", "collect", "dataset_meta", "finished", "load_dataset",
           "sequence_seed", "verify_dataset"]
