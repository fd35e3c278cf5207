"""Import a foreign episode store (the authors' `replay_buffer.zip`, a UMI or DP replay buffer)
into a new gelfusion store, so that new episodes can be appended next to the released ones."""

from __future__ import annotations

import logging
import os

from gelfusion.data.episodes import META_DTYPES, EpisodeMeta, EpisodeStore

log = logging.getLogger(__name__)


def import_store(
    src: str | os.PathLike,
    dst: str | os.PathLike,
    task: str = "",
    image_compressor=None,
    overwrite: bool = False,
) -> EpisodeStore:
    """Copy every committed episode of `src` into a new store at `dst`, episode by episode.

    Low-dim float64 streams become the schema's float32; images are decoded and stored with
    `dst`'s codec (lossless Blosc by default: no second lossy pass over JPEG-XL frames, at the
    price of a larger store). Per-episode meta is copied where `src` has it; otherwise each
    episode gets `task` and source "import:<src name>".
    """
    with EpisodeStore(src) as source:
        out = EpisodeStore.create(dst, image_compressor=image_compressor, overwrite=overwrite)
        for i in range(source.n_episodes):
            have = source.episode_meta(i)
            meta = EpisodeMeta(task=task, source=f"import:{source.name}")
            for field in META_DTYPES:
                if field in have:
                    setattr(meta, field, have[field])
            out.append_episode(source.get_episode(i), meta)
        log.info(
            "imported %d episodes (%d frames) from %s", out.n_episodes, out.n_frames, source.name
        )
    return out
