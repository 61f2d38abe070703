"""A finished run's frame read back for the block: its fix, its craters, its corrected image.

Each frame comes from its run folder (``OUT/<image_id>``): the resect stage's ``fix.json``
(the single-frame pose and position covariance; a ``no_fix`` that kept its rejected
estimate, ``rejected_estimate``, is taken too, marked as such: the block's own tests decide
whether it joins) and ``residuals.csv`` (the inliers: the
detected centres with the rim-ellipse offset removed and their detection noise), the
detect stage's ``craters.csv`` (the detection count), the sidecar (camera, time), the
correct stage's ``corrected.tif``, ``mask.tif`` and ``mapping.npz`` (for the tie points).
The stage files are read with :mod:`pipeline.io.stagefiles`.

The craters' points and catalogue errors are those of stage ``resect``'s model with the
``cat_*`` settings its manifest recorded (:func:`catalogue_model`): the catalogue centre
raised to the rim plane the detected ellipse belongs to, and the horizontal and height sigma
from the crater's diameter.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from pipeline.block.adjust import BlockFrame, CraterTable
from pipeline.core.errors import InputError, StageError
from pipeline.geometry.camera import camera_from_sidecar
from pipeline.io.sidecar import load_sidecar
from pipeline.io.stagefiles import read_craters, read_fix, read_residuals
from pipeline.resect.noise import NoiseModel, catalogue_sigmas, rim_plane_points

__all__ = ["FrameRecord", "read_frame", "time_seconds", "catalogue_model", "crater_table",
           "estimate_of"]

#: the columns of residuals.csv the block reads
NEED = ("catalogue_id", "u_centre_px", "v_centre_px", "sigma_det_px")


@dataclass
class FrameRecord:
    """One frame of a block as read from its run folder.

    Attributes
    ----------
    image_id : str
    fix : dict
        The resect stage's ``fix.json``.
    estimate : str
        ``"fixed"``, ``"rejected"`` (a no_fix's kept estimate) or ``"none"``.
    why_not : str
        For ``"none"``: why there is no estimate.
    camera : camera model
    time_s : float
        Seconds since 2000-01-01T00:00:00 UTC.
    R0, C0 : ndarray, shape (3, 3) and (3,)
        The single-frame pose (``nan`` without one).
    P0 : ndarray, shape (3, 3)
        Its position covariance, km^2.
    uv : ndarray, shape (N, 2)
        The inliers' rim-plane centres in raw pixels.
    sigma_px : ndarray, shape (N,)
    ids : ndarray, shape (N,), object
        Their catalogue ids.
    cat_config : dict
        The resect stage's settings (the ``cat_*`` keys are its catalogue model).
    serial : str or None
        The ISIS serial number (sidecar ``source.isis_serial_number``).
    stamp : str
        When the resect stage finished (ISIS form, seconds).
    correct_dir : Path or None
        The correct stage's folder.
    n_detected : int
    """

    image_id: str
    fix: dict
    estimate: str
    why_not: str
    camera: object
    time_s: float
    R0: np.ndarray
    C0: np.ndarray
    P0: np.ndarray
    uv: np.ndarray
    sigma_px: np.ndarray
    ids: np.ndarray
    cat_config: dict
    serial: str | None = None
    stamp: str = ""
    correct_dir: Path | None = None
    n_detected: int = 0

    def block_frame(self, crater_rows) -> BlockFrame:
        """The :class:`BlockFrame` of this record, its observations indexing ``crater_rows``."""
        return BlockFrame(self.camera, self.R0, self.C0, self.uv,
                          np.asarray(crater_rows, int), self.sigma_px, self.time_s)


def time_seconds(time_utc: str) -> float:
    """An ISO 8601 UTC time as seconds since 2000-01-01T00:00:00 UTC (leap seconds ignored:
    the block needs the differences of frames seconds apart)."""
    t = datetime.fromisoformat(time_utc.strip().rstrip("Z").replace(" ", "T"))
    if t.tzinfo is None:
        t = t.replace(tzinfo=UTC)
    return (t - datetime(2000, 1, 1, tzinfo=UTC)).total_seconds()


def estimate_of(fix: dict) -> tuple[str, dict | None, str]:
    """The single-frame estimate of a ``fix.json``: ``("fixed", fix, "")``, ``("rejected",
    its rejected estimate, "")`` or ``("none", None, why)``."""
    if fix.get("status") == "fixed":
        return "fixed", fix, ""
    rej = fix.get("rejected_estimate")
    if isinstance(rej, dict) and "position_km" in rej and "cam_from_world_rotation" in rej:
        return "rejected", rej, ""
    return "none", None, f"{fix.get('status', 'no status')}: {fix.get('reason', '')}".rstrip(": ")


def read_frame(image_dir: Path, *, resect_dir: Path | None, meta: Path,
               correct_dir: Path | None, stamp: str = "", config: dict | None = None,
               fix: dict | None = None) -> FrameRecord:
    """Read one frame of a block.

    Parameters
    ----------
    image_dir : Path
        ``OUT/<image_id>``.
    resect_dir, correct_dir : Path or None
        The stage folders of its fix (``resect_dir`` None: the run ended before resect, and
        ``fix`` is its ``fix.json``; ``correct_dir`` None: no tie points for it).
    fix : dict, optional
        The run's ``OUT/<image_id>/fix.json``: its ``stages`` name the stage folders (the
        resect stage's own ``fix.json`` has none).
    meta : Path
        Its sidecar.
    stamp : str, optional
        When the fix was made (ISIS ``YYYY-MM-DDTHH:MM:SS``).
    config : dict, optional
        The resect settings the fix was made with (its manifest's ``config``).

    Returns
    -------
    FrameRecord

    Raises
    ------
    InputError
        A stage file that cannot be read or lacks a column the block needs.
    """
    rows, det_uv = [], np.zeros((0, 2))
    stages = dict((fix or {}).get("stages") or {})
    try:
        if resect_dir is not None:
            fix = read_fix(resect_dir / "fix.json")
            fix.setdefault("stages", stages)
            if (resect_dir / "residuals.csv").is_file():
                rows = read_residuals(resect_dir / "residuals.csv", need=NEED)
        craters = _craters_of(image_dir, fix or {})
        if craters is not None:
            det_uv, _ = read_craters(craters)
    except StageError as exc:
        raise InputError(None, str(exc)) from None
    fix = dict(fix or {})
    side = load_sidecar(meta)
    camera = camera_from_sidecar(side.camera, path=meta)
    kind, est, why = estimate_of(fix)
    nan3 = np.full(3, np.nan)
    R0, C0, P0 = np.full((3, 3), np.nan), nan3, np.full((3, 3), np.nan)
    if est is not None:
        try:
            R0 = np.asarray(est["cam_from_world_rotation"], float).reshape(3, 3)
            C0 = np.asarray(est["position_km"], float).reshape(3)
            P0 = np.asarray(est["position_cov_km2"], float).reshape(3, 3)
        except (KeyError, TypeError, ValueError):
            raise InputError(resect_dir / "fix.json",
                             "the estimate needs position_km (3), position_cov_km2 (3, 3) "
                             "and cam_from_world_rotation (3, 3)") from None
    if kind != "none" and not rows:
        kind, why = "none", "no inliers in residuals.csv"
    try:
        uv = np.array([[float(r["u_centre_px"]), float(r["v_centre_px"])] for r in rows])
        sig = np.array([float(r["sigma_det_px"]) for r in rows])
    except ValueError:
        raise InputError(resect_dir / "residuals.csv", "a row without numbers") from None
    ids = np.array([r["catalogue_id"] for r in rows], dtype=object)
    serial = (side.extra.get("source") or {}).get("isis_serial_number")
    return FrameRecord(
        image_id=str(fix.get("image_id", image_dir.name)), fix=fix, estimate=kind,
        why_not=why, camera=camera, time_s=time_seconds(side.time_utc), R0=R0, C0=C0, P0=P0,
        uv=uv.reshape(-1, 2), sigma_px=sig, ids=ids, cat_config=dict(config or {}),
        serial=str(serial) if serial else None, stamp=stamp, correct_dir=correct_dir,
        n_detected=int(len(det_uv)))


def _craters_of(image_dir: Path, fix: dict) -> Path | None:
    """The detect stage's craters.csv that ``fix`` names, None when it names none."""
    vkey = (fix.get("stages") or {}).get("detect")
    if not vkey:
        return None
    found = sorted(image_dir.glob(f"[0-9][0-9]_detect/{vkey}/craters.csv"))
    if not found:
        raise InputError(image_dir / "fix.json", f"names detect result {vkey!r}, not found")
    return found[0]


def catalogue_model(xyz_km, D_km, config: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stage ``resect``'s catalogue model (:mod:`pipeline.resect.noise`) with its recorded
    settings.

    Parameters
    ----------
    xyz_km : array_like, shape (M, 3)
        Catalogue centres, ME km.
    D_km : array_like, shape (M,)
        Diameters, km.
    config : dict
        The resect settings (``cat_rim_height_rel``, ``cat_rim_height_max_km``,
        ``cat_sigma_km``, ``cat_sigma_xy_rel``, ``cat_sigma_h_floor_km``, ``cat_sigma_h_rel``,
        ``cat_sigma_h_max_km``).

    Returns
    -------
    X : ndarray, shape (M, 3)
        The centres raised to the rim plane, ME km.
    sigma_xy_km, sigma_h_km : ndarray, shape (M,)
    """
    keys = ("cat_rim_height_rel", "cat_rim_height_max_km", "cat_sigma_km", "cat_sigma_xy_rel",
            "cat_sigma_h_floor_km", "cat_sigma_h_rel", "cat_sigma_h_max_km")
    try:
        c = {k: float(config[k]) for k in keys}
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"the resect settings lack a catalogue model key ({exc})") from None
    model = NoiseModel.from_config(c)
    s_xy, s_h = catalogue_sigmas(D_km, model=model)
    return rim_plane_points(xyz_km, D_km, model=model), s_xy, s_h


def crater_table(records: list[FrameRecord], catalogue, *, source: Path | None = None
                 ) -> tuple[CraterTable, np.ndarray, list[np.ndarray]]:
    """The block's crater table from the frames' inliers.

    Parameters
    ----------
    records : list of FrameRecord
        With one catalogue model among them.
    catalogue : pipeline.catalogue.catalogue.Catalogue

    Returns
    -------
    table : CraterTable
    ids : ndarray, shape (M,), object
        The catalogue id of each row.
    rows : list of ndarray (N_i,), int
        Each record's observations as rows of the table.
    """
    models = {tuple(sorted((k, v) for k, v in r.cat_config.items() if k.startswith("cat_")))
              for r in records}
    if len(models) > 1:
        raise InputError(source, "the frames' fixes used different catalogue error models "
                                 "(one block, one model: rerun them with one config)")
    ids = np.array(sorted({str(i) for r in records for i in r.ids}), dtype=object)
    where = {c: k for k, c in enumerate(ids)}
    crow = catalogue.rows_of_ids(ids) if len(ids) else np.zeros(0, int)
    if np.any(crow < 0):
        raise InputError(source, f"the catalogue has no crater {ids[crow < 0][0]!r}")
    D = np.asarray(catalogue.column("diameter_km"), float)[crow]
    cfg = records[0].cat_config if records else {}
    X, s_xy, s_h = catalogue_model(catalogue.xyz_km[crow], D, cfg) if len(ids) else (
        np.zeros((0, 3)), np.zeros(0), np.zeros(0))
    rows = [np.array([where[str(i)] for i in r.ids], int) for r in records]
    return CraterTable(X, s_xy, s_h), ids, rows
