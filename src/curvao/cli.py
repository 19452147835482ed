"""Command-line interface: ``curvao loop`` runs one closed loop on the stored system;
``curvao config`` prints the configuration (the defaults, or files merged onto them);
``curvao instrument`` writes a system file for one's own curvature instrument;
``curvao show`` prints a summary of a store; ``curvao seal`` records checksums in stores
written before curvao recorded them."""

from __future__ import annotations

import os

# One loop runs on one core (parallelism is across loops). Pinning the BLAS pool
# also makes results bit-identical whatever the machine: a threaded float32
# matrix-vector product sums in a thread-count-dependent order.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from curvao import __version__
from curvao.config.loading import load_settings
from curvao.config.messages import ConfigError
from curvao.config.settings import Settings
from curvao.control.bank import make_bank_entry, select_defocus
from curvao.store.integrity import StoreIntegrityError
from curvao.system import System, make_system_dataset


def _progress_printer(stream, every: float = 0.05):
    start = time.perf_counter()
    state = {"next": every}
    tty = stream.isatty()

    def report(t: int, total: int) -> None:
        frac = t / total
        if frac + 1e-12 >= state["next"] or t == total:
            rate = t / max(time.perf_counter() - start, 1e-9)
            eta = (total - t) / rate
            stream.write(
                ("\r" if tty else "") + f"  iteration {t:>7d}/{total} ({100 * frac:5.1f} %)  "
                f"{rate:6.1f} it/s  eta {eta:6.1f} s" + ("" if tty else "\n")
            )
            stream.flush()
            state["next"] = frac + every
        if t == total and tty:
            stream.write("\n")

    return report


def _load_system(results: Path, settings: Settings, log) -> System:
    """The stored system if it matches ``settings``, else one built in memory.

    The command never writes into ``results/``: the stores belong to the
    Snakemake pipeline, which tracks how they were made. A store it uses is checked
    against its checksums first (:class:`curvao.store.integrity.StoreIntegrityError` otherwise).
    """
    from curvao.store.integrity import check_store
    from curvao.store.zarr_io import open_store

    path = results / "system.zarr"
    want = settings.stage_hash("system")
    if path.exists():
        ds = open_store(path, verify=False)
        if ds.attrs.get("stage_hash") == want:
            check_store(path)
            return System.from_dataset(ds.load(), settings)
        log(
            f"{path} was built from another configuration (hash {ds.attrs.get('stage_hash')}, "
            f"now {want}): building the system in memory"
        )
    else:
        log(f"{path} missing: building the system in memory (`snakemake -j2 {path}` stores it)")
    return System.from_dataset(make_system_dataset(settings), settings)


def _command_matrix(
    results: Path, system: System, settings: Settings, defocus: float, log
) -> np.ndarray:
    from curvao.store.integrity import check_store
    from curvao.store.zarr_io import open_store

    path = results / "bank.zarr"
    if path.exists():
        bank = open_store(path, verify=False)
        if bank.attrs.get("stage_hash") == settings.stage_hash("bank"):
            check_store(path)
            try:
                return np.asarray(select_defocus(bank, defocus)["command_matrix"].values)
            except KeyError as err:
                log(f"{err.args[0]}: calibrating at {defocus} m in memory")
        else:
            log(f"{path} was built from another configuration: calibrating in memory")
    else:
        log(f"{path} missing: calibrating at {defocus} m in memory")
    entry = make_bank_entry(system, settings, defocus)
    return np.asarray(entry["command_matrix"].values)


def cmd_loop(args: argparse.Namespace) -> int:
    """Run one closed loop and print its long-exposure Strehl."""
    from curvao.pipeline.runner.loop_runs import run_loop

    paths = args.config or []
    overrides: dict = {"loop": {"gain": args.gain}}
    if args.iterations is not None:
        overrides["loop"]["iterations"] = args.iterations
        overrides["loop"]["discard_iterations"] = min(
            args.discard if args.discard is not None else 50, args.iterations - 1
        )
    elif args.discard is not None:
        overrides["loop"]["discard_iterations"] = args.discard
    if args.magnitude is not None:
        overrides.setdefault("source", {})["magnitude"] = args.magnitude
    if args.seed is not None:
        overrides["seed"] = args.seed
    try:
        settings = load_settings(*paths, overrides=overrides)
    except ConfigError as err:
        print(f"curvao: {err}", file=sys.stderr)
        return 2
    if args.realization < 0:
        print(f"curvao: --realization {args.realization} must be >= 0", file=sys.stderr)
        return 2
    if not 0 < args.seeing <= 5:
        print(f"curvao: --seeing {args.seeing} must lie in (0, 5] arcsec", file=sys.stderr)
        return 2
    focal = settings.telescope.focal_length_m
    if not 0 < args.defocus < focal:
        print(f"curvao: --defocus {args.defocus} must lie in (0, {focal}) m", file=sys.stderr)
        return 2

    def log(msg: str) -> None:
        if not args.quiet:
            print(f"curvao: {msg}", file=sys.stderr)

    results = Path(args.results)
    try:
        system = _load_system(results, settings, log)
        cmat = _command_matrix(results, system, settings, args.defocus, log)
    except StoreIntegrityError as err:
        print(f"curvao: {err}", file=sys.stderr)
        return 2
    from curvao.system import for_realization

    system = for_realization(system, args.realization)  # realisation 0: the system itself
    sensor = system.sensor(args.defocus)
    n_it = settings.loop.iterations
    log(
        f'loop: seeing {args.seeing}" defocus {args.defocus} m gain {args.gain} '
        f"{n_it} iterations, Fresnel grid {sensor.n} px"
    )
    progress = None if args.quiet else _progress_printer(sys.stderr)
    t0 = time.perf_counter()
    res = run_loop(
        system,
        cmat,
        args.seeing,
        args.defocus,
        args.gain,
        sensor=sensor,
        keep_voltages=False,
        progress=progress,
        realization=args.realization,
    )
    wall = time.perf_counter() - t0
    out = {
        "strehl": res.strehl,
        "seeing": args.seeing,
        "defocus": args.defocus,
        "gain": args.gain,
        "iterations": n_it,
        "discard_iterations": res.discard,
        "magnitude": settings.source.magnitude,
        "seed": settings.seed,
        "realization": args.realization,
        "science_wavelength_m": settings.loop.science_wavelength_m,
        "residual_rms_rad": float(np.mean(res.residual_rms[res.discard :])),
        "fresnel_grid": sensor.n,
        "wall_s": wall,
        "iter_per_s": n_it / wall,
        "curvao_version": __version__,
    }
    if args.json:
        print(json.dumps(out))
    else:
        print(
            f"long-exposure Strehl at {out['science_wavelength_m'] * 1e6:.2f} um: "
            f'{res.strehl:.3f}  (seeing {args.seeing}", l = {args.defocus} m, g = {args.gain}, '
            f"{n_it} iterations, residual {out['residual_rms_rad']:.3f} rad rms at "
            f"{settings.wfs.wavelength_m * 1e6:.2f} um)"
        )
    return 0


def cmd_config(args: argparse.Namespace) -> int:
    """Print the defaults (with their comments), or the files merged onto them."""
    from curvao.config.loading import DEFAULT_CONFIG, load_config

    if not args.config:
        sys.stdout.write(DEFAULT_CONFIG.read_text(encoding="utf-8"))
        return 0
    try:
        merged = load_config(*args.config)
    except ConfigError as err:
        print(f"curvao: {err}", file=sys.stderr)
        return 2
    import yaml

    sys.stdout.write(yaml.safe_dump(merged, sort_keys=False, default_flow_style=None))
    return 0


def cmd_instrument(args: argparse.Namespace) -> int:
    """Write a system file for a curvature instrument, its grids scaled by Eq. 4."""
    from curvao.pipeline.instrument.system_file import instrument_config, instrument_yaml

    try:
        system = instrument_config(
            args.diameter, args.obstruction, args.subapertures, args.rings, args.rate
        )
        text = instrument_yaml(system, args.name)
    except (ValueError, ConfigError) as err:
        print(f"curvao instrument: {err}", file=sys.stderr)
        return 2
    if args.output is None:
        sys.stdout.write(text)
        return 0
    out = Path(args.output)
    if out.exists() and not args.force:
        print(f"curvao instrument: {out} exists (--force replaces it)", file=sys.stderr)
        return 2
    out.write_text(text, encoding="utf-8")
    print(f"wrote {out}: `snakemake -n calibration --configfile {out}` shows the cost")
    return 0


def cmd_show(args: argparse.Namespace) -> int:
    """Print a readable summary of a store, or the values of one of its variables."""
    from curvao.store.show import run

    return run(args.store, args.var, verify=args.verify)


def cmd_seal(args: argparse.Namespace) -> int:
    """Record checksums in stores written before curvao recorded them."""
    from curvao.store.integrity import seal_store
    from curvao.store.zarr_io import open_store

    status = 0
    for path in args.stores:
        try:
            open_store(path, verify=False).close()  # a curvao store at all?
            found = seal_store(path)
        except (FileNotFoundError, ValueError) as err:
            print(f"curvao seal: {err}", file=sys.stderr)
            status = 2
            continue
        print(f"sealed {found.message()}")
    return status


def build_parser() -> argparse.ArgumentParser:
    """Argument parser of the ``curvao`` command."""
    p = argparse.ArgumentParser(prog="curvao", description=__doc__)
    p.add_argument("--version", action="version", version=f"curvao {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    lp = sub.add_parser("loop", help="run one closed loop and print its long-exposure Strehl")
    lp.add_argument("--seeing", type=float, required=True, help="seeing FWHM at 0.5 um [arcsec]")
    lp.add_argument("--defocus", type=float, required=True, help="defocus l in the f/60 beam [m]")
    lp.add_argument("--gain", type=float, required=True, help="integrator gain, in (0, 2]")
    lp.add_argument("--iterations", type=int, help="loop iterations (default: config)")
    lp.add_argument("--discard", type=int, help="initial iterations discarded (default: config)")
    lp.add_argument("--magnitude", type=float, help="star magnitude (default: config)")
    lp.add_argument("--seed", type=int, help="master random seed (default: config)")
    lp.add_argument(
        "--realization",
        type=int,
        default=0,
        help="realisation whose phase screen and noise stream the loop uses, as in the "
        "sweep (default: 0)",
    )
    lp.add_argument(
        "--config",
        action="append",
        metavar="YAML",
        help="configuration file(s), merged in order onto the defaults (`curvao config` "
        "prints them)",
    )
    lp.add_argument("--results", default="results", help="folder of the stores (default: results)")
    lp.add_argument("--json", action="store_true", help="print the result as one JSON object")
    lp.add_argument("--quiet", action="store_true", help="no progress or notes on stderr")
    lp.set_defaults(func=cmd_loop)
    cp = sub.add_parser(
        "config",
        help="print the default configuration, or the given files merged onto it (validated)",
    )
    cp.add_argument("config", nargs="*", metavar="YAML", help="configuration files, in order")
    cp.set_defaults(func=cmd_config)
    ip = sub.add_parser(
        "instrument",
        help="write a system file for a curvature instrument (grids scaled by Eq. 4)",
    )
    ip.add_argument("--diameter", type=float, required=True, help="telescope diameter D [m]")
    ip.add_argument("--obstruction", type=float, required=True, help="central obstruction [m]")
    ip.add_argument("--subapertures", type=int, required=True, help="number of sub-apertures N")
    ip.add_argument(
        "--rings", type=int, nargs="+", metavar="N_K",
        help="sub-apertures per ring, centre outwards (default: nearly square sectors)",
    )  # fmt: skip
    ip.add_argument("--rate", type=float, default=1000.0, help="loop rate [Hz] (default 1000)")
    ip.add_argument("--name", default="my instrument", help="name in the file's header")
    ip.add_argument("-o", "--output", metavar="YAML", help="file to write (default: stdout)")
    ip.add_argument("--force", action="store_true", help="replace an existing --output file")
    ip.set_defaults(func=cmd_instrument)
    sp = sub.add_parser("show", help="print a readable summary of a curvao store")
    sp.add_argument("store", metavar="STORE", help="a Zarr store, e.g. results/fits.zarr")
    sp.add_argument("--var", metavar="NAME", help="print the values of this variable instead")
    sp.add_argument(
        "--verify",
        action="store_true",
        help="only check the store against its checksums (exit status 1 if they do not match)",
    )
    sp.set_defaults(func=cmd_show)
    zp = sub.add_parser(
        "seal",
        help="record checksums in stores written before curvao recorded them (stores you trust)",
    )
    zp.add_argument("stores", nargs="+", metavar="STORE", help="a Zarr store without checksums")
    zp.set_defaults(func=cmd_seal)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``curvao`` command."""
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
