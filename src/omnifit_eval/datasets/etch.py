"""ETCH's evaluation splits of 4D-DRESS and CAPE (MIT, see ``NOTICE``), and their frame rules.

* 4D-DRESS: 393 train takes, 128 test takes (the dataset's reconstruction and parsing benchmark
  takes, 2 per outfit); the default test set takes every 10th frame of each test take
  (``sorted(frames)[::10]``, ETCH's ``get_splitted_ids_4d-dress.py``): 1,943 frames, listed in
  ``etch_splits.json`` as ``{subject}_{Inner|Outer}_Take{n}_{frame:05d}``.
* CAPE: test subjects 00122, 00159, 00215; the other 12 are train.
"""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path
from typing import Any

__all__ = ["ETCH_PATH", "etch_lists", "dress_test_takes", "dress_ratio10_frames", "cape_test_subjects",
           "take_path", "split_frame_id", "every_nth"]

ETCH_PATH = Path(__file__).with_name("etch_splits.json")


@cache
def etch_lists() -> dict[str, Any]:
    """The shipped lists (``4d-dress``: train / test / test_sampled_ratio10_frames; ``cape``; ``_source``)."""
    return json.loads(ETCH_PATH.read_text())


def dress_test_takes() -> list[str]:
    """The 128 4D-DRESS test takes, e.g. ``00122_Inner_Take5``."""
    return list(etch_lists()["4d-dress"]["test"])


def dress_ratio10_frames() -> list[str]:
    """The 1,943 frame ids of ETCH's ratio-10 4D-DRESS test set."""
    return list(etch_lists()["4d-dress"]["test_sampled_ratio10_frames"])


def cape_test_subjects() -> list[str]:
    return list(etch_lists()["cape"]["test_subjects"])


def take_path(root: Path, take: str) -> Path:
    """``00122_Inner_Take5`` -> ``root/00122/Inner/Take5``."""
    parts = take.split("_")
    if len(parts) != 3 or parts[1] not in ("Inner", "Outer") or not parts[2].startswith("Take"):
        raise ValueError(f"not a 4D-DRESS take id: {take!r} (expected like 00122_Inner_Take5)")
    return Path(root) / parts[0] / parts[1] / parts[2]


def split_frame_id(frame_id: str) -> tuple[str, int]:
    """``00122_Inner_Take5_00011`` -> (``00122_Inner_Take5``, 11)."""
    take, _, frame = frame_id.rpartition("_")
    if not take or not frame.isdigit():
        raise ValueError(f"not a 4D-DRESS frame id: {frame_id!r} (expected like 00122_Inner_Take5_00011)")
    return take, int(frame)


def every_nth(frames: list[int], n: int) -> list[int]:
    """ETCH's subsampling of one take / sequence: the sorted frames at positions 0, n, 2n, ..."""
    return sorted(frames)[::n]
