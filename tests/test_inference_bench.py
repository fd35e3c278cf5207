"""`gelfusion bench --json`: one row per path with the documented keys, speed-up vs this run."""

import json

from gelfusion.cli import main


def test_bench_json_rows_have_the_documented_keys(capsys):
    args = ["bench", "--sizes", "small", "--paths", "reference", "cache-fp32", "--calls", "2"]
    assert main([*args, "--warmup", "1", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["path"] for r in rows] == ["reference", "cache-fp32"]
    for row in rows:
        assert {"preset", "size", "path", "device", "median_ms", "p95_ms", "hz", "speedup"} <= set(
            row
        )
        assert row["median_ms"] > 0 and abs(row["hz"] - 1000 / row["median_ms"]) < 1e-6
    assert rows[0]["speedup"] == 1.0
