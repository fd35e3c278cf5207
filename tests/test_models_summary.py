"""`gelfusion model-summary`: counts that match the paper's encoders, JSON keys, one-line errors."""

import json

from gelfusion.cli import main


def test_paper_summary_counts_vit_b16_and_resnet18_sizes(capsys):
    assert main(["model-summary", "--preset", "gelfusion", "--size", "paper", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert 85e6 < summary["modules"]["vision_encoder"] < 87e6  # ViT-B/16 without head
    # ResNet-18 trunk (11.2 M) + AttentionPool2d (1.1 M) + frame projection (1.6 M)
    assert 11e6 < summary["modules"]["tactile_encoder_left"] < 15e6
    assert summary["cond_dim"] == 2 * 1536 + 4 + 20
    assert summary["total_params"] == sum(summary["modules"].values())


def test_summary_rejects_unknown_field_in_one_line(capsys):
    assert main(["model-summary", "--size", "small", "policy.unet.widths=[1]"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("ConfigError: unknown field 'policy.unet.widths'") and "\n" not in err
