"""Numbers reported in the literature, entered as data with their source.

They were measured on the **real** CAPE and 4D-DRESS test sets (ETCH's splits, SMPL-X ground truth)
by the OmniFit paper, not here: reports show them under "reported in the literature, real data",
never ranked together with rows measured on this toolkit's synthetic splits.
All values are centimetres.
"""

from __future__ import annotations

__all__ = ["PROTOCOL", "SOURCE", "REPORTED", "reported_rows"]

SOURCE = ("Cai et al., \"OmniFit: Multi-modal 3D Body Fitting via Scale-agnostic Dense Landmark Prediction\", "
          "arXiv preprint")
_T1 = f"{SOURCE}, Table 1 (comparison with point cloud body fitting methods; SMPL-X versions of every baseline)"
_T2 = f"{SOURCE}, Table 2 (comparison with multi-view body fitting, 4D-DRESS)"
#: the evaluation protocol of every reported row (omnifit_eval.datasets.protocols): the OmniFit paper scores SMPL-X
#: versions of every method against SMPL-X ground truth; ETCH's own tables (SMPL ground truth) are protocol "etch"
PROTOCOL = "paper"
_COLS = ("v2v_all_cm", "v2v_hands_cm", "v2v_head_cm", "v2v_body_cm", "mpjpe_all_cm", "mpjpe_hands_cm", "mpjpe_head_cm",
         "mpjpe_body_cm")

# method: (CAPE V2V All/Hands/Head/Body, MPJPE All/Hands/Head/Body, 4D-DRESS the same 8)
_TABLE1 = {
    "IPNet": (5.529, 7.454, 5.485, 5.001, 5.611, 6.600, 4.527, 4.399, 7.495, 8.881, 7.378, 7.178, 7.380, 8.606, 5.973, 5.894),
    "PTF": (2.341, 3.880, 2.038, 2.099, 2.641, 3.377, 1.720, 1.767, 3.297, 4.938, 3.338, 2.785, 3.567, 4.607, 2.612, 2.248),
    "NICP": (1.736, 2.741, 1.184, 1.827, 2.074, 2.565, 1.042, 1.597, 4.085, 6.224, 3.323, 3.993, 4.862, 6.142, 2.540, 3.521),
    "ArtEq": (2.202, 3.417, 2.011, 1.943, 2.405, 3.055, 1.693, 1.589, 3.072, 4.537, 3.145, 2.636, 3.378, 4.170, 2.335, 2.156),
    "ETCH": (1.567, 3.449, 1.236, 1.240, 2.002, 2.833, 0.928, 1.007, 2.408, 5.108, 1.997, 2.178, 3.459, 4.695, 1.420, 2.141),
    "OmniFit": (0.672, 0.670, 0.492, 0.798, 0.659, 0.670, 0.469, 0.689, 0.589, 0.834, 0.511, 0.570, 0.662, 0.782, 0.433, 0.539),
}
# method: (4D-DRESS V2V All, MPJPE All); input: multi-view RGB with camera poses (EasyMocap, DiffProxy),
# point cloud (OmniFit), point cloud + front image (OmniFit + adapter)
_TABLE2 = {
    "EasyMocap": (3.047, 4.029, "multi-view RGB"),
    "DiffProxy": (2.093, 2.630, "multi-view RGB"),
    "OmniFit": (0.589, 0.662, "point cloud"),
    "OmniFit + adapter": (0.539, 0.622, "point cloud + front image"),
}


def _rows() -> list[dict]:
    rows = []
    for method, vals in _TABLE1.items():
        for k, dataset in enumerate(("CAPE", "4D-DRESS")):
            rows.append({"method": method, "dataset": dataset, "table": "1", "input": "point cloud", "protocol": PROTOCOL,
                         "metrics": dict(zip(_COLS, vals[8 * k : 8 * k + 8])), "source": _T1})
    for method, (v2v, mpjpe, inp) in _TABLE2.items():
        rows.append({"method": method, "dataset": "4D-DRESS", "table": "2", "input": inp, "protocol": PROTOCOL,
                     "metrics": {"v2v_all_cm": v2v, "mpjpe_all_cm": mpjpe}, "source": _T2})
    return rows


#: every reported row: {method, dataset ("CAPE" | "4D-DRESS"), table, input, protocol, metrics {key: cm}, source}
REPORTED: tuple[dict, ...] = tuple(_rows())
LABEL = "reported, real CAPE / 4D-DRESS"


def reported_rows(dataset: str | None = None, table: str | None = None) -> list[dict]:
    """The reported rows, optionally of one dataset ("CAPE" / "4D-DRESS") and table ("1" / "2")."""
    return [dict(r, label=LABEL) for r in REPORTED
            if (dataset is None or r["dataset"] == dataset) and (table is None or r["table"] == table)]
