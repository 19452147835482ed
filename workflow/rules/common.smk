# What the stage files share, and no rules of its own (the Snakemake workflow template's
# common.smk): the configuration read, checked and parsed once; the stage hashes; the
# wildcard values and target lists the rules expand; the input functions.

import sys
from pathlib import Path

from snakemake.exceptions import WorkflowError
from snakemake_interface_executor_plugins.settings import ExecMode

from curvao.config import (
    DEFAULT_CONFIG,
    ConfigError,
    defocus_label,
    parse_settings,
    workflow_config,
)
from curvao.pipeline.sweep.tasks import planned_cost
from curvao.pipeline.adaptive.magnitude_scan import check_magnitude_scan
from curvao.pipeline.sweep.store import part_hash, part_labels, store_hash
from curvao.snakemake.snakehooks import on_start, stores_of_other_configuration, store_warnings
from curvao.system import fresnel_grids


# The configuration as curvao reads it: the defaults (curvao.config.DEFAULT_CONFIG, shown in
# a clone as config/config.yaml), every --configfile (duplicate
# keys refused, which Snakemake's loader would silently merge) and the --config values with
# their YAML types; validated, and the run stopped before the DAG is built (no job runs) if
# it is invalid. Snakemake's own reading is replaced by it, so every rule sees the same.
try:
    _curvao_config = workflow_config(
        DEFAULT_CONFIG,
        list(workflow.overwrite_configfiles),
        workflow.config_settings.overwrite_config,
    )
except ConfigError as err:
    raise WorkflowError(f"invalid curvao configuration: {err}") from None
config.clear()
config.update(_curvao_config)

# The validated configuration, parsed once, for the library functions called here and in
# the rules (the rule scripts parse their own, curvao.snakemake.rulescript.rule_settings).
SETTINGS = parse_settings(config, validate=False)

# Each rule takes the hash of the configuration sections its stage depends on as a
# parameter, so Snakemake reruns exactly the stages whose inputs changed.
HASH = dict(SETTINGS.stage_hashes)
DEFOCUS_LABELS = [defocus_label(value) for value in SETTINGS.bank.defocus_m]
FRESNEL_GRIDS = sorted(set(fresnel_grids(SETTINGS).values()))


# Stores that differ from their checksums, or have none, are named when Snakemake starts
# (it judges stores by their modification times only). Ctrl-C or SIGTERM to snakemake
# stops the running jobs (Snakemake alone would wait for them to finish), and backups left
# by interrupted jobs are cleared (curvao.snakemake.snakehooks). Every store output is flagged
# update(): Snakemake keeps the previous store while its job runs (the scripts replace it
# atomically at the end) and puts its copy back if the job fails.
if workflow.exec_mode == ExecMode.DEFAULT:
    for line in store_warnings(Path("results")):
        print(f"curvao: warning: {line}", file=sys.stderr)
    # The report's captions quote the configuration: they must be the figures' own.
    if any(arg.startswith("--report") for arg in sys.argv):
        made_with = {**HASH, "sweep": store_hash(SETTINGS)}  # the whole sweep store's
        other = stores_of_other_configuration(Path("results"), made_with)
        if other:
            raise WorkflowError(
                "the report would caption figures made with another configuration than this "
                f"one (config_hash {SETTINGS.config_hash}): {', '.join(other)}. Give the "
                "--configfile options of the run that made them, or rerun it first"
            )
    # A dry run (-n) also says what the sweep, the costly stage, will take.
    if workflow.output_settings.dryrun:
        print(f"curvao: {planned_cost(SETTINGS, max(workflow.cores or 1, 1))}", file=sys.stderr)


# The magnitude scan's own checks (its scenario configured, photon noise on), before any
# job runs; the configuration's other checks ran in workflow_config above.
try:
    check_magnitude_scan(SETTINGS)
except ConfigError as err:
    raise WorkflowError(f"invalid curvao configuration: {err}") from None

SWEEP_PARTS = part_labels(SETTINGS)
SWEEP_REALIZATIONS = [str(r) for r in range(SETTINGS.realizations.count)]

# The figures the configured scenarios provide (Fig. 3 always; Fig. N when a scenario has
# `figure: N`) and the scan's store and figure (none when magnitude_scan is null).
ADAPTIVE_FIGURES = ["results/figures/fig3.png"] + [
    f"results/figures/fig{n}.png"
    for n in sorted({spec.figure for spec in SETTINGS.adaptive.scenarios} - {None})
]
MAGNITUDE_SCAN_TARGETS = (
    [
        "results/magnitude_scan.zarr",
        "results/figures/magnitude_scan.png",
        "results/figures/magnitude_scan.pdf",
    ]
    if SETTINGS.magnitude_scan is not None
    else []
)


def sweep_reference(wildcards):
    """Realisation 0's part of the same seeing (realisations > 0 plan their window on it)."""
    if int(wildcards.realization) == 0:
        return []
    return f"results/sweep/realization_0/seeing_{wildcards.seeing}.zarr"


def sweep_part_hash(wildcards):
    """The stage hash of one sweep part (realisation 0's tasks or a realisation's window)."""
    return part_hash(SETTINGS, int(wildcards.realization))


def adaptive_seeing_files(wildcards=None):
    """Recorded seeing files of the scenarios (relative to the working directory)."""
    return [spec.path for spec in SETTINGS.adaptive.scenarios if spec.sequence == "file"]
