"""make_gelfusion_pre_post_processors: LeRobot's pipelines for the gelfusion policy type.

GelFusion normalises inside the model (poses relative to the last observed one, ranges fitted on
the data), so these pipelines only rename, batch and move tensors; no LeRobot normaliser step.
"""

from __future__ import annotations

from typing import Any

from lerobot.processor import (
    AddBatchDimensionProcessorStep,
    DeviceProcessorStep,
    RenameObservationsProcessorStep,
    make_policy_processor_pipelines,
)

from .configuration_gelfusion import GelFusionConfig


def make_gelfusion_pre_post_processors(
    config: GelFusionConfig, dataset_stats: dict[str, Any] | None = None
):
    """(preprocessor, postprocessor) for `config`; `dataset_stats` is unused (see module doc)."""
    return make_policy_processor_pipelines(
        input_steps=[
            RenameObservationsProcessorStep(rename_map={}),
            AddBatchDimensionProcessorStep(),
            DeviceProcessorStep(device=config.device),
        ],
        output_steps=[DeviceProcessorStep(device="cpu")],
    )
