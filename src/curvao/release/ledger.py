"""The ledger of a kept run directory (``ledger.json``: one entry per archived store) and
the check of a run directory as a whole.

A run directory (:mod:`curvao.release.publish`) holds the sweep's part stores, the final
stores, the ledger and, when finished, a manifest. :func:`check_run` verifies all of it
together: every store against its checksums, the ledger against the directory, one
package tree, the manifest against the stores (``python -m curvao.release.publish DIR
--check``).
"""

from __future__ import annotations

import json
from pathlib import Path

from curvao.store.integrity import verify_store
from curvao.store.zarr_io import open_store

__all__ = [
    "LEDGER",
    "check_one_physics",
    "check_run",
    "kept_stores",
    "read_ledger",
    "store_damage",
    "write_ledger",
]

LEDGER = "ledger.json"


def kept_stores(dest: Path) -> list[str]:
    """The stores in a run directory (parts and final stores), relative to it."""
    found = sorted(p.relative_to(dest).as_posix() for p in dest.glob("parts/*/*/*.zarr"))
    return found + sorted(p.name for p in dest.glob("*.zarr"))


def read_ledger(dest: Path) -> dict[str, dict]:
    """The run directory's ledger; ``{}`` for a new run (no ledger and no store yet).

    Raises
    ------
    ValueError
        If the ledger cannot be read or is not a mapping, or if it is missing beside
        stores of the run: without it those stores would be remade, or trusted, blindly.
    """
    path = dest / LEDGER
    if not path.exists():
        kept = kept_stores(dest)
        if kept:
            raise ValueError(
                f"{path}: missing, but {dest} holds {len(kept)} stores of the run (e.g. "
                f"{kept[0]}); restore the ledger from git (git checkout -- {path}), or delete "
                "the stores to start the run anew"
            )
        return {}
    try:
        ledger = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise ValueError(
            f"{path}: cannot be read ({err}); restore it from git (git checkout -- {path})"
        ) from None
    if not isinstance(ledger, dict):
        raise ValueError(f"{path}: not a ledger (a JSON object of stores)")
    return ledger


def write_ledger(dest: Path, ledger: dict[str, dict]) -> None:
    tmp = dest / f".{LEDGER}.tmp"
    tmp.write_text(json.dumps(ledger, indent=1, sort_keys=True) + "\n")
    tmp.replace(dest / LEDGER)


def check_one_physics(dest: Path, expected: str | None = None, allow_modified: bool = False) -> str:
    """The one ``package_tree`` of every archived store; raise if there are several, if
    any is unknown or (unless ``allow_modified``, for trying the tool out) made by
    uncommitted code, or if it differs from ``expected`` (the running code's).

    Raises
    ------
    ValueError
        Naming the stores of each package tree.
    """
    trees: dict[str, list[str]] = {}
    for key, entry in sorted(read_ledger(dest).items()):
        trees.setdefault(str(entry.get("package_tree")), []).append(key)
    if expected is not None:
        trees.setdefault(expected, [])
    bad = [
        t
        for t in trees
        if t in ("None", "unknown") or (t.endswith("+modified") and not allow_modified)
    ]
    if len(trees) > 1 or bad:
        lines = [
            f"  {tree}: {', '.join(keys) or '(the running code)'}" for tree, keys in trees.items()
        ]
        raise ValueError(
            f"{dest}: the stores were made by more than one package tree, or by uncommitted "
            "code; remake the stores of the others with one committed tree (delete them "
            "from the ledger and the directory):\n" + "\n".join(lines)
        )
    return next(iter(trees), expected or "unknown")


def store_damage(path: Path) -> str | None:
    """What is wrong with a kept store (None: it verifies against its checksums)."""
    try:
        found = verify_store(path)
    except (OSError, ValueError) as err:
        return f"{path}: cannot be read as a store ({err})"
    if found.status == "unchecked":
        return f"{path}: records no checksums"
    return None if found.ok else found.message()


def check_run(dest: Path) -> list[str]:
    """Everything wrong with a run directory, one sentence each (empty: it is whole).

    Every store (parts and final stores) verifies against its checksums; the ledger and
    the directory name the same stores, and each entry's creation time is its store's;
    the stores come from one committed package tree (:func:`check_one_physics`); the
    manifest, once written, lists the final stores present and that tree.
    """
    dest = Path(dest)
    try:
        ledger = read_ledger(dest)
    except ValueError as err:
        return [str(err)]
    kept = set(kept_stores(dest))
    problems = [
        f"{dest / key}: in {LEDGER} but missing from the directory"
        for key in sorted(set(ledger) - kept)
    ]
    problems += [f"{dest / key}: not in {LEDGER}" for key in sorted(kept - set(ledger))]
    for key in sorted(kept & set(ledger)):
        found = store_damage(dest / key)
        if found:
            problems.append(found)
            continue
        created = open_store(dest / key, verify=False).attrs.get("created_utc")
        if created != ledger[key].get("created_utc"):
            problems.append(
                f"{dest / key}: created {created}, but {LEDGER} records "
                f"{ledger[key].get('created_utc')} (a store replaced without its entry)"
            )
    try:
        tree = check_one_physics(dest)
    except ValueError as err:
        problems.append(str(err))
        tree = None
    manifest = dest / "manifest.json"
    if manifest.exists():
        try:
            written = json.loads(manifest.read_text())
            listed, recorded = sorted(written["stores"]), written["package_tree"]
        except (OSError, ValueError, KeyError, TypeError) as err:
            return [*problems, f"{manifest}: cannot be read ({err})"]
        present = sorted(p.name for p in dest.glob("*.zarr"))
        if listed != present:
            problems.append(f"{manifest}: lists the stores {listed}, the directory has {present}")
        if tree is not None and recorded != tree:
            problems.append(f"{manifest}: package tree {recorded}, the stores' is {tree}")
    return problems
