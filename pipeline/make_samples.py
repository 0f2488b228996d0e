"""Regenerate the shipped sample cases (``sample_images/case1..3``) deterministically.

``python -m pipeline.make_samples [--out sample_images] [--cases 1 2 3] [--px-per-cm 40]``

Each case is a "laboratory" direct shear test whose motion does NOT come from the model
the pipeline runs (that would compare the model with itself):

- the specimen is a bidisperse packing (0.5 / 0.9 cm, 3:2 by weight) settled by the DEM with
  the laboratory's own constants: interparticle friction 18 deg (the model uses 16 and 8),
  rod-box friction 12 deg, contact stiffnesses 0.7 times the paper's;
- it is sheared with those constants; the photos during shearing show the laboratory state at
  x = 0.2, 0.4 and 0.6 cm plus random non-affine noise (0.02 mm in position, 0.3 deg in
  rotation per rod, the imperfections of a real specimen);
- the apparatus record (x, y, shear force) is the laboratory run's, sampled every 0.01 cm
  with measurement noise (2 um in y, 1 % of the normal load in force);
- the photos are rendered by :mod:`imaging.render` with blur, lens distortion, vignetting,
  uneven light, noise and JPEG; ``truth/`` holds the renderer's ground truth.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from dem.apparatus import Apparatus
from dem.model import ContactLaw, ContactParams
from dem.settle import settle
from dem.shear import ShearTest
from pipeline.stages import atomic_write, write_text

log = logging.getLogger(__name__)

LAB_PHI_MU_DEG = 18.0
LAB_PHI_UW_DEG = 12.0
LAB_STIFFNESS_FACTOR = 0.7
NOISE_POSITION_M = 2e-5
NOISE_ROTATION_DEG = 0.3
NOISE_Y_M = 2e-6
NOISE_FORCE_FRACTION = 0.01
PHOTO_X_M = (0.002, 0.004, 0.006)


def lab_law(phi_mu_deg: float = LAB_PHI_MU_DEG, phi_uw_deg: float = LAB_PHI_UW_DEG,
            stiffness_factor: float = LAB_STIFFNESS_FACTOR, phi_plate_deg: float | None = None) -> ContactLaw:
    """The laboratory's contact law: not the model's (see the module docstring).

    The defaults are the shipped samples' laboratory. A test that needs a "laboratory" made
    by the model itself (e.g. calibration with a known friction angle) passes the model's
    constants: ``stiffness_factor=1`` and ``phi_plate_deg`` the model's rod-plate angle
    (None: the plate has the interparticle angle ``phi_mu_deg``). Angles in degrees.
    """
    def params(phi):
        return ContactParams.from_angle(9.0e9 * stiffness_factor, 3.0e8 * stiffness_factor, 7.9e4, 1.4e4, phi)
    return ContactLaw(disc_disc=params(phi_mu_deg), disc_box=params(phi_uw_deg),
                      disc_plate=params(phi_mu_deg if phi_plate_deg is None else phi_plate_deg))


def _case_toml(px_per_cm: float, distortion=(-0.02, 0.0), photo_x=PHOTO_X_M, width_m: float = 0.20,
               lower_depth_m: float = 0.05, x_max: float = 0.01, phis=(16, 8), phi_uw_deg: float = LAB_PHI_UW_DEG) -> str:
    lines = [
        "# A rendered sample case: see ../README.md for how it was made.",
        "[photos]", 'before = "before.jpg"',
    ]
    for x in photo_x:
        lines += ["[[photos.during]]", f'file = "x{round(x * 1e4):03d}.jpg"', f"x_m = {x}"]
    lines += [
        "", "[imaging]", f"px_per_cm = {px_per_cm:g}", "diameters_cm = [0.5, 0.9]",
        "# the lens's radial coefficients, as a checkerboard calibration would give them",
        f"distortion = [{distortion[0]:g}, {distortion[1]:g}]",
        "", "[apparatus]", f"width_m = {width_m:g}", f"lower_depth_m = {lower_depth_m:g}",
        "", "[material]", f"phi_mu_deg = [{', '.join(f'{p:g}' for p in phis)}]", f"phi_uw_deg = {phi_uw_deg:g}",
        "", "[test]", "surcharge_Pa = 49000.0", f"x_max_m = {x_max:g}",
    ]
    return "\n".join(lines) + "\n"


def make_case(out: Path, seed: int, px_per_cm: float = 40.0, x_max: float = 0.01, rate: float = 0.02,
              height_m: float = 0.10, width_m: float = 0.20, lower_depth_m: float = 0.05, photo_x=PHOTO_X_M,
              phis=(16, 8), lab_phi_mu_deg: float = LAB_PHI_MU_DEG, lab_phi_uw_deg: float = LAB_PHI_UW_DEG,
              lab_stiffness_factor: float = LAB_STIFFNESS_FACTOR, lab_phi_plate_deg: float | None = None) -> dict:
    """Make one case folder; returns a short description.

    ``width_m``, ``height_m`` (specimen), ``lower_depth_m``, ``photo_x`` (shear displacements
    of the photos, m), ``x_max`` (end of the laboratory test and of the model's) and ``phis``
    (friction angles the case asks the model to run) size smaller cases for tests.
    ``lab_*`` are the laboratory's constants (:func:`lab_law`; the defaults make the shipped
    samples); the case file's ``phi_uw_deg`` is ``lab_phi_uw_deg``.
    """
    from imaging.packing import bidisperse_packing
    from imaging.render import PLATE_THICKNESS_M, RenderOptions, render_specimen

    out.mkdir(parents=True, exist_ok=True)
    (out / "truth").mkdir(exist_ok=True)
    rng = np.random.default_rng(seed)
    pk = bidisperse_packing(width_m=width_m, height_m=height_m, rng=seed)
    app = Apparatus(width=width_m, lower_depth=lower_depth_m, upper_height=height_m - lower_depth_m + 0.03)
    law = lab_law(lab_phi_mu_deg, lab_phi_uw_deg, lab_stiffness_factor, lab_phi_plate_deg)
    lab = settle(pk.xy_m, pk.r_m, app, law, max_time_s=1.0).state
    with tempfile.TemporaryDirectory() as tmp:
        res = ShearTest(lab, app, law, tmp, rate=rate, x_max=x_max, record_every=5e-5, snapshots_at=photo_x,
                        phi_uw_deg=lab_phi_uw_deg).run()
        snaps = {}
        for x in photo_x:
            with np.load(Path(tmp) / "snapshots" / f"x{round(x * 1e4):03d}.npz", allow_pickle=False) as s:
                snaps[x] = {"xy_m": s["xy_m"].copy(), "theta_rad": s["theta_rad"].copy(), "x_m": float(s["x_m"]),
                            "plate": s["body2_pose"].copy()}
        with np.load(Path(tmp) / "snapshots" / "A.npz", allow_pickle=False) as s:
            xy0, th0, plate0 = s["xy_m"].copy(), s["theta_rad"].copy(), s["body2_pose"].copy()
    marker0 = rng.uniform(0.0, 360.0, len(pk.r_m))
    seeds = rng.integers(0, 2**62, len(pk.r_m))
    # a fixed camera: one field of view for every photo, with room for the lower half's travel
    top = float(plate0[1]) + 0.5 * app.plate_thickness + 0.015
    base = RenderOptions(px_per_cm=px_per_cm, jpeg_quality=90, view_m=(-0.025, width_m + 0.025 + x_max, -0.025, top))

    def photo(name, xy, marker, lower_shift, plate_bottom):
        opt = replace(base, lower_shift_m=lower_shift, plate_y_m=plate_bottom)
        rr = render_specimen(xy, pk.r_m, marker, options=opt, rng=seed * 100 + len(name), texture_seed=seeds,
                             orientation_deg=marker, size_class=pk.size_class, box_width_m=width_m,
                             lower_depth_m=lower_depth_m)
        rr.write(out / f"{name}.jpg")
        rr.write_truth(out / "truth" / f"{name}.csv")
        return rr

    def plate_bottom(pose) -> float:
        # The renderer draws the plate level; the model's plate tilts slightly. Draw it at the
        # highest point of its underside so that it never hides a rod the model has under it.
        c, s_ = math.cos(pose[2]), abs(math.sin(pose[2]))
        return float(pose[1] - 0.5 * app.plate_thickness * c + 0.5 * app.plate_width * s_)

    # and a fixed upper half: its walls keep the height the renderer gives them in the photo
    # before (its default follows the plate: until Dec 2026 they rose with it in the later
    # photos, which imaging.correct_camera_motion reads as a camera motion)
    base = replace(base, upper_depth_m=max(plate_bottom(plate0) + 0.5 * PLATE_THICKNESS_M - lower_depth_m, 0.02))
    photo("before", xy0, marker0, 0.0, plate_bottom(plate0))
    for x in photo_x:
        s = snaps[x]
        xy = s["xy_m"] + rng.normal(0.0, NOISE_POSITION_M, s["xy_m"].shape)
        rot = np.degrees(s["theta_rad"] - th0) + rng.normal(0.0, NOISE_ROTATION_DEG, len(th0))
        name = f"x{round(x * 1e4):03d}"
        photo(name, xy, np.mod(marker0 + rot, 360.0), s["x_m"], plate_bottom(s["plate"]))
        truth = np.column_stack([np.arange(len(th0)), xy0, xy - xy0, rot])
        _savetxt(out / "truth" / f"{name}_motion.csv", truth, "id,x0_m,y0_m,dx_m,dy_m,dtheta_deg")
    rec = res.record
    keep = np.searchsorted(rec["x_m"], np.arange(0.0, x_max + 1e-12, 1e-4))
    keep = np.clip(keep, 0, len(rec["x_m"]) - 1)
    n_load = rec["normal_load_N_per_m"][0]
    apparatus = np.column_stack([
        rec["x_m"][keep], rec["y_m"][keep] + rng.normal(0, NOISE_Y_M, keep.size),
        rec["force_upper_N_per_m"][keep] + rng.normal(0, NOISE_FORCE_FRACTION * n_load, keep.size),
    ])
    _savetxt(out / "apparatus.csv", apparatus, "x_m,y_m,shear_force_N_per_m")
    write_text(out / "case.toml", _case_toml(px_per_cm, base.distortion, photo_x, width_m, lower_depth_m, x_max, phis,
                                             lab_phi_uw_deg))
    info = {"seed": seed, "n_rods": int(len(pk.r_m)), "px_per_cm": px_per_cm, "lab_phi_mu_deg": lab_phi_mu_deg,
            "lab_phi_uw_deg": lab_phi_uw_deg, "lab_stiffness_factor": lab_stiffness_factor,
            "lab_peak_ratio_apparent": res.summary["peak_ratio_apparent"],
            "lab_residual_ratio_apparent": res.summary["residual_ratio_apparent"]}
    write_text(out / "truth" / "lab.json", json.dumps(info, indent=2))
    return info


def _savetxt(path: Path, table: np.ndarray, header: str) -> None:
    atomic_write(path, lambda tmp: np.savetxt(tmp, table, delimiter=",", comments="", fmt="%.9g", header=header))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="sample_images")
    p.add_argument("--cases", type=int, nargs="*", default=[1, 2, 3])
    p.add_argument("--px-per-cm", type=float, default=40.0)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    for case in args.cases:
        info = make_case(Path(args.out) / f"case{case}", seed=case, px_per_cm=args.px_per_cm)
        log.info("case%d: %s", case, json.dumps(info))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
