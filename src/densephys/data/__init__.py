"""densephys.data: rollout datasets (collection, integrity, reading)."""

from densephys.data.collect import DatasetMismatchError, collect, sequence_seed
from densephys.data.integrity import DatasetDamagedError, verify_dataset
from densephys.data.reader import dataset_meta, finished, load_dataset

__all__ = ["DatasetMismatchError", "DatasetDamagedError", "collect", "dataset_meta", "finished", "load_dataset",
           "sequence_seed", "verify_dataset"]
