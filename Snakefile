# curvao: curvature-wavefront-sensor AO pipeline (Kellerer, Chun & Ftaclas reproduction).
#
#   snakemake -j2                                   full reproduction, config/config.yaml
#   snakemake -j2 --configfile config/quick.yaml    same physics on a reduced grid
#   snakemake -j2 results/bank.zarr                 system and command-matrix bank only
#   snakemake -j2 calibration --configfile config/systems/macao.yaml
#                                                   k2, k3 and l0(seeing) of another instrument
#
# Extra --configfile files are merged onto config/config.yaml; the merged configuration is
# validated before any job runs. Outputs go under the working directory (results/, logs/).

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
from curvao.pipeline.sweep import planned_cost
from curvao.pipeline.sweep_store import store_hash as sweep_store_hash
from curvao.workflow.snakehooks import on_start, stores_of_other_configuration, store_warnings
from curvao.system import fresnel_grids


configfile: str(DEFAULT_CONFIG)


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
# the rules (the rule scripts parse their own, curvao.workflow.rulescript.rule_settings).
SETTINGS = parse_settings(config, validate=False)

# Each rule takes the hash of the configuration sections its stage depends on as a
# parameter, so Snakemake reruns exactly the stages whose inputs changed.
HASH = dict(SETTINGS.stage_hashes)
DEFOCUS_LABELS = [defocus_label(value) for value in SETTINGS.bank.defocus_m]
FRESNEL_GRIDS = sorted(set(fresnel_grids(SETTINGS).values()))


# Stores that differ from their checksums, or have none, are named when Snakemake starts
# (it judges stores by their modification times only). Ctrl-C or SIGTERM to snakemake
# stops the running jobs (Snakemake alone would wait for them to finish), and backups left
# by interrupted jobs are cleared (curvao.workflow.snakehooks). Every store output is flagged
# update(): Snakemake keeps the previous store while its job runs (the scripts replace it
# atomically at the end) and puts its copy back if the job fails.
if workflow.exec_mode == ExecMode.DEFAULT:
    for line in store_warnings(Path("results")):
        print(f"curvao: warning: {line}", file=sys.stderr)
    # The report's captions quote the configuration: they must be the figures' own.
    if any(arg.startswith("--report") for arg in sys.argv):
        made_with = {**HASH, "sweep": sweep_store_hash(SETTINGS)}  # the whole sweep store's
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


onstart:
    on_start(workflow)


include: "workflow/rules/system.smk"
include: "workflow/rules/fft.smk"
include: "workflow/rules/bank.smk"
include: "workflow/rules/sweep.smk"
include: "workflow/rules/longexposure.smk"
include: "workflow/rules/fits.smk"
include: "workflow/rules/figures.smk"
include: "workflow/rules/adaptive.smk"
include: "workflow/rules/calibration.smk"


rule all:
    input:
        "results/bank.zarr",
        "results/sweep.zarr",
        "results/longexposure.zarr",
        "results/fits.zarr",
        "results/figures/fig2.png",
        "results/figures/fig2.pdf",
        "results/k3.zarr",
        "results/adaptive.zarr",
        "results/calibration.zarr",
        "results/calibration/l0_table.csv",
        "results/calibration/summary.md",
        ADAPTIVE_FIGURES,
        MAGNITUDE_SCAN_TARGETS,
    default_target: True
