"""Progress that shows in logs: plain lines when the output is not a terminal."""

from __future__ import annotations

import io
import re
import time

from omnifit.cli import main
from omnifit_data.progress import format_seconds, progress, progress_line


def test_plain_lines_at_least_every_interval():
    buf = io.StringIO()  # not a terminal
    with progress(10, completed=2, label="job", unit="samples", interval=0.05, stream=buf) as advance:
        time.sleep(0.3)  # nothing finishes for a while: the heartbeat still prints
        advance(3)
    lines = buf.getvalue().splitlines()
    assert len(lines) >= 5 and all(ln.startswith("progress job: ") for ln in lines)
    assert lines[0].startswith("progress job: 2/10 samples (20.0%)") and "ETA unknown" in lines[0]
    assert lines[-1].startswith("progress job: 5/10 samples (50.0%)") and "samples/s" in lines[-1]


def test_line_format():
    assert progress_line("x", 5, 10, "shards", 10.0, 5) == \
        "progress x: 5/10 shards (50.0%), 0.5 shards/s, elapsed 10.0 s, ETA 10.0 s"
    assert format_seconds(192) == "3 min 12 s" and format_seconds(7500) == "2 h 05 min"


def test_generate_piped_prints_progress(tmp_path, capsys):
    from shards_helpers import FAKE, TINY

    cfg = tmp_path / "c.yaml"
    cfg.write_text(f"name: fake\nnum_samples: 4\nsamples_per_shard: 2\nseed: 1\nbody_model: {TINY}\ngenerator: {FAKE}\n"
                   "synth: {num_points: 64, num_points_partial: 32, image_size: 8, num_landmarks: 8}\n")
    assert main(["data", "generate", "--config", str(cfg), "--out", str(tmp_path / "o"), "--workers", "0"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"^progress fake -> .*: 0/4 samples", out, re.M) and re.search(r"^progress fake -> .*: 4/4 samples", out, re.M)
    assert main(["data", "verify", str(tmp_path / "o")]) == 0
    assert re.search(r"^progress verifying .*: 2/2 shards", capsys.readouterr().out, re.M)
