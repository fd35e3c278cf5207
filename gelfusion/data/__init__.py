"""Episode storage (zarr, atomic appends) and the training dataset (windows, padding, augmentation).

`SequenceDataset` and the transforms import torch; they load on first use so that
`from gelfusion.data import EpisodeStore` stays light for writers and the CLI.
"""

from gelfusion.data.codecs import register_codecs
from gelfusion.data.convert import import_store
from gelfusion.data.episodes import EpisodeMeta, EpisodeStore

__all__ = ["EpisodeMeta", "EpisodeStore", "SequenceDataset", "import_store", "register_codecs"]


def __getattr__(name: str):
    if name == "SequenceDataset":
        from gelfusion.data.dataset import SequenceDataset

        return SequenceDataset
    raise AttributeError(name)
