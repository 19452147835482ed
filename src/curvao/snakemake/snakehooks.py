"""What curvao's Snakefile adds to a Snakemake run: a look at the stores, stopping jobs
on a signal, and the backups Snakemake keeps of the stores a job replaces.

Stores. Snakemake judges a store by its modification time only, so it sees nothing to do
where a chunk was deleted or an attribute edited. :func:`store_warnings` compares every
store under ``results/`` with its recorded checksums (attributes and file listing only,
in milliseconds) when Snakemake starts, and warns about those that differ or have none;
the rules themselves check their inputs in full before computing.

Stopping. On Ctrl-C or SIGTERM, Snakemake stops starting jobs but waits for the running
ones to finish, and it sends them nothing; a terminal's Ctrl-C reaches them only because
they share its process group. A signal sent to the ``snakemake`` process alone (``kill``,
a batch system, a parent script) therefore left the sweep and its dask workers running
to the end of their work. :func:`forward_signals_to_jobs` hands every such signal on to
the running jobs as SIGTERM first (the rule scripts unwind on it, so the sweep closes its
workers and keeps its finished tasks in ``results/work/``), and kills whatever is still
running after :data:`GRACE_S` seconds.

Backups. The rules flag their stores ``update()``: Snakemake then does not delete a
store before rerunning its job, copies it to ``.snakemake/backups/`` and puts the copy
back if the job fails, so a failed rerun leaves the previous store in place. (The scripts
replace a store only at the end, atomically, so the store is never half written.) A job
that is interrupted leaves its copy behind, and Snakemake refuses to make a new one over
it (``FileExistsError``) when the job runs again; :func:`settle_backups` clears such
copies before any job starts.
"""

from __future__ import annotations

import os
import shutil
import signal
import sys
import threading
from pathlib import Path

from curvao.store.integrity import quick_check

GRACE_S = 10.0
"""Seconds a job has after SIGTERM before it is killed."""


def terminate_descendants(grace_s: float = GRACE_S) -> None:
    """SIGTERM to every descendant process now, SIGKILL to those left after ``grace_s``."""
    import psutil

    procs = psutil.Process().children(recursive=True)
    for proc in procs:
        try:
            proc.terminate()
        except psutil.NoSuchProcess:
            pass

    def reap() -> None:
        _, alive = psutil.wait_procs(procs, timeout=grace_s)
        for proc in alive:
            try:
                proc.kill()
            except psutil.NoSuchProcess:
                pass

    threading.Thread(target=reap, name="curvao-stop-jobs", daemon=True).start()


def forward_signals_to_jobs() -> None:
    """On SIGINT or SIGTERM, stop the running jobs, then do what was done before.

    Installs a handler for each signal that terminates every descendant of this process
    (see :func:`terminate_descendants`) and then calls the handler in place before (for
    Snakemake: raise ``KeyboardInterrupt``, or its own graceful exit on SIGTERM). Call it
    where Snakemake has installed its handlers, i.e. in ``onstart``. A signal that is
    ignored stays ignored.
    """
    for sig in (signal.SIGINT, signal.SIGTERM):
        previous = signal.getsignal(sig)
        if previous is signal.SIG_IGN:
            continue

        def handler(signum, frame, previous=previous):
            terminate_descendants()
            if callable(previous):
                previous(signum, frame)
            elif signum == signal.SIGINT:
                raise KeyboardInterrupt
            else:
                raise SystemExit(128 + signum)

        signal.signal(sig, handler)


def settle_backups(backups: Path, workdir: Path) -> list[str]:
    """Deal with the copies that interrupted jobs left in Snakemake's backup folder.

    For each copy of a path under ``workdir``: where that path exists (a store is written
    whole or not at all, so it is a complete one) the copy is deleted; where it is missing,
    the copy is moved back.

    Parameters
    ----------
    backups : Path
        ``.snakemake/backups`` of the working directory.
    workdir : Path
        The working directory (the copies mirror paths relative to it).

    Returns
    -------
    list of str
        One line per copy dealt with.
    """
    done: list[str] = []
    if not backups.is_dir():
        return done
    for root, dirs, files in os.walk(backups):
        rel_root = Path(root).relative_to(backups)
        entries = [d for d in dirs if d.endswith(".zarr")] + files
        for name in entries:
            copy = Path(root) / name
            target = workdir / rel_root / name
            if target.exists():
                if copy.is_dir():
                    shutil.rmtree(copy)
                else:
                    copy.unlink()
                done.append(f"{target.relative_to(workdir)} is there: dropped its old backup")
            else:
                target.parent.mkdir(parents=True, exist_ok=True)
                os.replace(copy, target)
                done.append(f"{target.relative_to(workdir)} was missing: restored from its backup")
        dirs[:] = [d for d in dirs if not d.endswith(".zarr")]
    return done


def store_warnings(results: Path) -> list[str]:
    """Warnings about the stores under ``results`` (work stores aside) that are damaged
    (:func:`curvao.store.integrity.quick_check`) or record no checksums."""

    lines: list[str] = []
    unchecked: list[str] = []
    for root, dirs, _ in os.walk(results):
        top = Path(root) == results
        dirs[:] = sorted(d for d in dirs if not d.startswith(".") and not (top and d == "work"))
        for name in [d for d in dirs if d.endswith(".zarr")]:
            path = Path(root, name)
            try:
                found = quick_check(path)
            except (OSError, ValueError) as err:
                lines.append(f"{path} cannot be read as a store: {err}")
                continue
            if found.status == "unchecked":
                unchecked.append(str(path))
            elif not found.ok:
                lines.append(found.message())
        dirs[:] = [d for d in dirs if not d.endswith(".zarr")]
    if unchecked:
        shown = ", ".join(unchecked[:4]) + (", ..." if len(unchecked) > 4 else "")
        lines.append(
            f"{len(unchecked)} {'store records' if len(unchecked) == 1 else 'stores record'} "
            "no checksums (written before curvao recorded "
            f"them): {shown}. The rules that read them will stop; rebuild them (snakemake -j2 "
            "--force STORE), or record checksums in those you trust: curvao seal STORE..."
        )
    return lines


#: The stores the report's figures are drawn from, with the captions' configuration.
REPORT_STORES = ("sweep.zarr", "fits.zarr", "adaptive.zarr", "magnitude_scan.zarr")


def stores_of_other_configuration(results: Path, stage_hashes: dict[str, str]) -> list[str]:
    """The figure stores under ``results`` (:data:`REPORT_STORES`) whose stage hash is not
    the one ``stage_hashes`` gives their stage: made with another configuration."""
    import zarr

    found = []
    for name in REPORT_STORES:
        path = results / name
        if not path.is_dir():
            continue
        try:
            attrs = zarr.open_group(str(path), mode="r").attrs
            stage, stored = attrs.get("stage"), attrs.get("stage_hash")
        except Exception as err:  # a damaged store: store_warnings names it
            found.append(f"{path} (unreadable: {type(err).__name__})")
            continue
        if stage in stage_hashes and stored != stage_hashes[stage]:
            found.append(f"{path} (config_hash {attrs.get('config_hash')})")
    return found


def on_start(workflow) -> None:
    """The Snakefile's ``onstart``: :func:`forward_signals_to_jobs`, :func:`settle_backups`."""
    forward_signals_to_jobs()
    persistence = Path(workflow.persistence.path)
    for line in settle_backups(persistence / "backups", Path.cwd()):
        print(f"curvao: {line}", file=sys.stderr)
