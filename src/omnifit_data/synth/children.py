"""Children's shapes in the open model's shape space, from anny's calibrated sampler.

The open model's shape PCA is of adults (ages 18-70, :mod:`omnifit_data.body.open_model.build`), so
N(0, I) draws adult proportions at every stature. anny's calibrated sampler also covers children. This
module samples children of ages 4-17, T-poses them as the build does
(:func:`~omnifit_data.body.open_model.build.tposed_samples`), projects each onto ``v_template + shapedirs @ betas + t`` (least squares over every
vertex, a free translation for the pelvis origin, a small ridge on every coefficient but the first:
unregularised, the youngest children's minor coefficients reach 20-30 and fold the mesh) and writes the
coefficients as :data:`~omnifit_data.synth.shapes.CHILD_BANK_FILE` with a ``children.json`` manifest (anny
version, seed, quality) in the open model's folder. The 16 adult components hold a teenager to about 2 mm
(mean vertex distance) and a 4-8 year old to about 11 mm (``children.json``). It lives in the synthesis layer
because it measures the bank with :mod:`omnifit_data.synth.shapes` (the body layer imports nothing else of
OmniFit). The generator's ``shape: child`` mode (:func:`omnifit_data.synth.shapes.sample_betas`) draws from
this bank; nothing at run time needs anny.

Needs the ``build`` extra (``pip install -e '.[build]'``, anny==0.6.2)::

    python -m omnifit_data.synth.children        # about 5 min on 2 cores

Arrays of ``children.npz`` (N children):

* ``betas`` [N,16] float32: shape coefficients on the open model;
* ``age`` [N] float32: anny's morphological age (years);
* ``stature_anny`` [N] float32: the T-posed anny mesh's extent along Y (metres);
* ``stature_model`` [N] float32: the open model's rest stature of ``betas`` (metres);
* ``rms_mm`` / ``mean_mm`` / ``max_mm`` [N] float32: vertex residual of the projection (millimetres);
* ``flipped_faces`` [N] int32: rest-mesh faces turned against the mean shape's
  (:func:`omnifit_data.synth.shapes.flipped_faces`).
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from omnifit_data.body.fileio import sha256_file, write_json
from omnifit_data.body.modelfile import write_model_npz
from omnifit_data.body.open_model.build import ANNY_VERSION, BuildConfig, _load_anny, tposed_samples

__all__ = ["ChildConfig", "project_on_shape_space", "build_children", "write_children", "main"]


@dataclasses.dataclass(frozen=True)
class ChildConfig:
    """Parameters of the children's bank (recorded in ``children.json``).

    Attributes:
        num_samples: children drawn from anny's calibrated sampler.
        age_range: morphological ages (years), uniform.
        seed: torch seed of anny's sampler (the adult build uses 0).
        shrink: the build's pull of weight and muscle towards 0.5 (:class:`.build.BuildConfig`).
        ridge: weight of the ridge on coefficients 2..K per vertex (see :func:`project_on_shape_space`).
            1e-7 is the smallest of 0 / 1e-7 / 3e-7 / 1e-6 / 3e-6 / 1e-5 with no folded child in 600: it caps
            the coefficients at 9.9 instead of 28.8 for +0.3 mm median RMS residual.
    """

    num_samples: int = 1536
    age_range: tuple[float, float] = (4.0, 17.0)
    seed: int = 7
    shrink: tuple[tuple[str, float], ...] = BuildConfig().shrink
    ridge: float = 1e-7


def project_on_shape_space(X: np.ndarray, template: np.ndarray, shapedirs: np.ndarray,
                           ridge: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares shape coefficients and translation of meshes on a linear shape space.

    Minimises ``sum_v |template_v + shapedirs_v @ b + t - X_v|^2 + ridge * V * |b[1:]|^2``: the first
    coefficient (the open model's stature direction) and the translation are free.

    Args:
        X: [n,V,3] meshes (metres) in the model's topology and frame.
        template: [V,3] the model's mean shape (metres).
        shapedirs: [V,3,K] shape directions (metres per unit).
        ridge: the penalty's weight per vertex (0: plain least squares).
    Returns:
        betas [n,K], translations [n,3] (metres) and the per-vertex residual distances [n,V] (metres)
        of ``template + shapedirs @ betas + t`` to ``X``.
    """
    V, _, K = shapedirs.shape
    A = np.concatenate([shapedirs.reshape(3 * V, K), np.tile(np.eye(3), (V, 1))], axis=1)  # [3V, K+3]
    B = (X - template[None]).reshape(len(X), 3 * V).T  # [3V, n]
    penalty = np.zeros(K + 3)
    penalty[1:K] = ridge * V
    sol = np.linalg.solve(A.T @ A + np.diag(penalty), A.T @ B)
    fit = (A @ sol).T.reshape(len(X), V, 3) + template[None]
    return sol[:K].T, sol[K:].T, np.linalg.norm(fit - X, axis=-1)


def build_children(config: ChildConfig = ChildConfig(), progress=print) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The bank's arrays (module docstring) and a quality report."""
    from omnifit_data.body import load_body_model
    from omnifit_data.synth.shapes import flipped_faces, statures

    t0 = time.time()
    _, torch, model = _load_anny()
    progress(f"anny {ANNY_VERSION} loaded ({time.time() - t0:.0f} s)")
    X, _, phen = tposed_samples(model, torch, config.num_samples, config.age_range, config.seed, config.shrink)
    progress(f"sampled and T-posed {config.num_samples} children ({time.time() - t0:.0f} s)")
    body = load_body_model("open")
    template = body.v_template.cpu().numpy().astype(np.float64)
    k = int(body.num_betas)
    dirs = body.dirs.cpu().numpy().astype(np.float64)[:, :, :k]
    betas, _, dist = project_on_shape_space(X, template, dirs, config.ridge)
    stature_model = statures(body, betas)
    flips = np.array([flipped_faces(body, b) for b in betas])
    ages = np.asarray(phen["age_years"], dtype=np.float64)
    arrays = {
        "betas": betas.astype(np.float32),
        "age": ages.astype(np.float32),
        "stature_anny": (X[:, :, 1].max(1) - X[:, :, 1].min(1)).astype(np.float32),
        "stature_model": stature_model.astype(np.float32),
        "rms_mm": (1000 * np.sqrt((dist ** 2).mean(1))).astype(np.float32),
        "mean_mm": (1000 * dist.mean(1)).astype(np.float32),
        "max_mm": (1000 * dist.max(1)).astype(np.float32),
        "flipped_faces": flips.astype(np.int32),
    }
    young = ages < 8.0
    q = lambda a: [round(float(v), 3) for v in np.percentile(a, [50, 95, 100])]  # noqa: E731
    report = {
        "count": int(len(betas)),
        "age_years_min_max": [round(float(ages.min()), 2), round(float(ages.max()), 2)],
        "stature_m_min_max": [round(float(arrays["stature_anny"].min()), 3), round(float(arrays["stature_anny"].max()), 3)],
        "rms_mm_p50_p95_max": q(arrays["rms_mm"]),
        "mean_mm_p50_p95_max": q(arrays["mean_mm"]),
        "mean_mm_p50_ages_4_8": round(float(np.median(arrays["mean_mm"][young])), 2),
        "mean_mm_p50_ages_13_17": round(float(np.median(arrays["mean_mm"][ages >= 13.0])), 2),
        "max_mm_p50_p95_max": q(arrays["max_mm"]),
        "stature_error_mm_p50_p95_max": q(1000 * np.abs(stature_model - arrays["stature_anny"])),
        "flipped_faces_p50_p95_max": q(flips),
        "betas_abs_max": round(float(np.abs(betas).max()), 2),
        "seconds": round(time.time() - t0, 1),
    }
    return arrays, report


def write_children(out_dir: str | Path, config: ChildConfig = ChildConfig(), progress=print) -> Path:
    """Build and write ``children.npz`` + ``children.json`` into ``out_dir``."""
    from omnifit_data.synth.shapes import CHILD_BANK_FILE

    out_dir = Path(out_dir)
    arrays, report = build_children(config, progress)
    path = write_model_npz(out_dir / CHILD_BANK_FILE, arrays)
    write_json(out_dir / "children.json", {
        "file": path.name,
        "sha256": sha256_file(path),
        "anny_version": ANNY_VERSION,
        "config": dataclasses.asdict(config),
        "model": "omnifit-open-smplx (manifest.json beside it); betas are its first 16 shape coefficients",
        "quality": report,
    })
    progress(json.dumps(report, indent=1))
    return path


def main(out_dir: str | Path | None = None) -> int:
    from omnifit_data.body.registry import OPEN_MODEL_PATH

    write_children(Path(out_dir) if out_dir else OPEN_MODEL_PATH.parent)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
