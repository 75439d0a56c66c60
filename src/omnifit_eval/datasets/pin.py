"""Maintainer tool: regenerate synthetic families, write their pin files and those files' sha256 into ``pinned.json``.

    python -m omnifit_eval.datasets.pin synth-cape-v1-mini synth-4ddress-v1-mini [--root DIR] [--workers N]

A synthetic family's pin is ``pins/<family>.json``: the sha256 of its spec and every sample's
numeric fingerprint (:mod:`~omnifit_eval.datasets.fingerprint`); ``pinned.json`` holds that file's
sha256, which is the family's identity (``Split.sha256``) on every machine. Run it only for a new
family version (after a generator change, bump the version in :mod:`~omnifit_eval.datasets.synthetic`
first): a pinned family must never change its pin.
Real splits pin the sha256 of their frame selection (:func:`omnifit_eval.datasets.real.selection_sha256`).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from omnifit_data.body.fileio import atomic_write, sha256_file, write_json
from omnifit_eval.datasets.registry import PINNED_PATH, SPLITS, default_root

NOTE = ("sha256 of each synthetic family's pin file (pins/<family>.json: its spec's sha256 and every sample's "
        "numeric fingerprint) and of each real split's frame selection; written by `python -m omnifit_eval.datasets.pin`. "
        "Never change an entry: bump the split version instead.")


def _write_pin(path: Path, pin: dict) -> None:
    """A pin file, atomically: its header indented, one compact line per sample (small, and diffs read per sample)."""
    head = json.dumps({k: v for k, v in pin.items() if k != "samples"}, indent=1)[:-2]
    lines = ",\n  ".join(json.dumps(s, separators=(",", ":")) for s in pin["samples"])
    with atomic_write(path, "w") as f:
        f.write(f'{head},\n "samples": [\n  {lines}\n ]\n}}\n')


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m omnifit_eval.datasets.pin", description=__doc__.splitlines()[0])
    ap.add_argument("keys", nargs="+", help="family names (synth-cape-v1, synth-cape-v1-mini, ...) or real split names")
    ap.add_argument("--root", default=None, help="where to generate the synthetic families (default: the data root)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--replace", action="store_true", help="overwrite an existing pin (only for an unreleased version)")
    args = ap.parse_args(argv)
    from omnifit_eval.datasets import store
    from omnifit_eval.datasets.synthetic import FAMILIES, PINS_DIR, prepare_family, spec_sha256

    data = json.loads(PINNED_PATH.read_text()) if PINNED_PATH.is_file() else {}
    pins = data.setdefault("splits", {})
    for key in args.keys:
        if key in pins and not args.replace:
            print(f"{key}: already pinned ({pins[key]['sha256']}); pass --replace to overwrite", file=sys.stderr)
            return 2
        if key in FAMILIES:
            fam = FAMILIES[key]
            root = Path(args.root) if args.root else default_root("synthetic")
            folder, _ = prepare_family(fam, root, None, workers=args.workers)
            man = json.loads((folder / store.MANIFEST).read_text())
            PINS_DIR.mkdir(exist_ok=True)
            pin = {"family": key, "spec_sha256": spec_sha256(man), "num_samples": fam.num_samples,
                   "note": "the same on every machine: sample files' bytes differ between CPUs, their fingerprints "
                           "agree within omnifit_eval.datasets.fingerprint.TOLERANCE",
                   "samples": [{"id": s["id"], "fingerprint": s["fingerprint"]} for s in man["samples"]]}
            _write_pin(PINS_DIR / f"{key}.json", pin)
            pins[key] = {"sha256": sha256_file(PINS_DIR / f"{key}.json"), "num_samples": fam.num_samples,
                         "generator_version": fam.sample_spec()["generator_version"]}
        elif key in SPLITS and SPLITS[key].source != "synthetic":
            from omnifit_eval.datasets.real import selection_sha256

            pins[key] = {"sha256": selection_sha256(SPLITS[key])}
        else:
            print(f"{key}: not a synthetic family or a real split", file=sys.stderr)
            return 2
        print(f"{key}: {pins[key]['sha256']}")
    write_json(PINNED_PATH, {"note": NOTE, "splits": dict(sorted(pins.items()))})
    return 0


if __name__ == "__main__":
    sys.exit(main())
