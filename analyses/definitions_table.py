"""k2 and k3 under the paper's definitions and curvao's variants, from a run's stores.

The paper defines theta50 as "the diameter of the circle that contains 50 % of the
intensity" of a long-exposure image without saying about which point; `longexposure.zarr`
holds it about the optical axis (``theta50``, what the fits use, as YAO's encircled
energy is taken about its image centre) and about the exposure's mean tilt
(``theta50_centred``, where an observer would centre the circle). k2 is refitted here
with each (pooled least-squares slope through the origin over every realisation's
points in the fit, and each realisation's own slope), with the run's own l0.

k3 depends on which sigma_phi^2 Eq. 5 reads (``adaptive.phase_variance``): each k3 store
given is reported with the definition it records (its ``phase_variance`` attribute;
stores made before that attribute read the piston-removed pupil variance).

Usage::

    python analyses/definitions_table.py RUN [--k3 K3_STORE ...]

``RUN`` holds ``fits.zarr`` and ``longexposure.zarr`` (``published/paper``, ``results``);
the k3 stores default to ``RUN/k3.zarr``. Prints a Markdown table.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def k2_fits(run: Path) -> list[tuple[str, str]]:
    """(definition, k2 text) for theta50 about the axis and about the image centroid."""
    from curvao import store
    from curvao.config.loading import load_settings
    from curvao.pipeline.sweep.fits import eq4_abscissa, fit_through_origin

    fits = store.open_store(run / "fits.zarr")
    longexp = store.open_store(run / "longexposure.zarr")
    repo_config = Path(__file__).resolve().parents[1] / "config" / "config.yaml"
    configs = [repo_config] + ([run / "config.yaml"] if (run / "config.yaml").exists() else [])
    s = load_settings(*configs)
    arcsec = np.pi / 180 / 3600
    reals = fits["realization"].values
    l0 = fits["l0"].transpose("realization", "seeing").values
    ok = fits["in_fit"].transpose("realization", "seeing").values.astype(bool)
    rows = []
    for name, label in (
        ("theta50", "about the optical axis (curvao's fits)"),
        ("theta50_centred", "about the exposure's mean tilt (image centroid)"),
    ):
        theta = longexp[name].sel(realization=reals).transpose("realization", "seeing").values
        x = eq4_abscissa(
            theta * arcsec,
            s.loop.science_wavelength_m,
            s.wfs.wavelength_m,
            s.telescope.focal_ratio * s.telescope.diameter_m,
            s.wfs.n_subapertures,
            s.telescope.diameter_m,
        )
        k2, err = fit_through_origin(x[ok], l0[ok])
        own = [fit_through_origin(x[r][ok[r]], l0[r][ok[r]])[0] for r in range(len(reals))]
        rows.append(
            (
                f"k2 (Eq. 4), theta50 {label}",
                f"{k2:.3f} +- {err:.3f}; per realisation "
                + ", ".join(f"{v:.3f}" for v in own)
                + f" (sd {np.std(own, ddof=1):.3f})",
            )
        )
    return rows


def k3_rows(paths: list[Path]) -> list[tuple[str, str]]:
    from curvao import store

    rows = []
    for path in paths:
        ds = store.open_store(path)
        definition = ds.attrs.get("phase_variance", "pupil")
        per = ds["k3_realization"].values if "k3_realization" in ds else []
        rows.append(
            (
                f"k3 (Eq. 5), sigma_phi^2 = {definition} ({path})",
                f"{float(ds['k3']):.3f} +- {float(ds['k3_uncertainty']):.3f}"
                + (
                    "; per realisation "
                    + ", ".join(f"{v:.3f}" for v in per)
                    + f" (sd {np.std(per, ddof=1):.3f})"
                    if len(per) > 1
                    else ""
                ),
            )
        )
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path)
    p.add_argument("--k3", type=Path, nargs="*", default=None)
    args = p.parse_args()
    for name in ("fits.zarr", "longexposure.zarr"):
        if not (args.run / name).exists():
            p.error(f"{args.run}: no {name}")
    k3 = args.k3 if args.k3 is not None else [args.run / "k3.zarr"]
    print("| quantity | value |\n| --- | --- |")
    for label, text in k2_fits(args.run) + k3_rows([k for k in k3 if k.exists()]):
        print(f"| {label} | {text} |")


if __name__ == "__main__":
    main()
