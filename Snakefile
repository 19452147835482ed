# curvao: curvature-wavefront-sensor AO pipeline (Kellerer, Chun & Ftaclas reproduction).
#
#   snakemake -j2                                   full reproduction, config/config.yaml
#   snakemake -j2 --configfile config/quick.yaml    same physics on a reduced grid
#   snakemake -j2 results/bank.zarr                 system and command-matrix bank only
#
# Extra --configfile files are merged onto config/config.yaml; the merged configuration is
# validated before any job runs. Outputs go under the working directory (results/, logs/).

from pathlib import Path

from snakemake.exceptions import WorkflowError

from curvao.config import (
    ConfigError,
    defocus_label,
    defocus_values,
    stage_hash,
    validate_config,
)
from curvao.system import fresnel_grids


configfile: str(Path(workflow.basedir) / "config" / "config.yaml")


# Stop before the DAG is built (no job runs) if the merged configuration is invalid.
try:
    validate_config(config)
except ConfigError as err:
    raise WorkflowError(f"invalid curvao configuration: {err}") from None

# Each rule takes the hash of the configuration sections its stage depends on as a
# parameter, so Snakemake reruns exactly the stages whose inputs changed.
HASH = {stage: stage_hash(config, stage) for stage in ("system", "calibration", "bank", "sweep", "longexposure", "fits", "k3", "adaptive", "magnitude_scan")}
DEFOCUS_LABELS = [defocus_label(value) for value in defocus_values(config)]
FRESNEL_GRIDS = sorted(set(fresnel_grids(config).values()))


include: "workflow/rules/system.smk"
include: "workflow/rules/fft.smk"
include: "workflow/rules/bank.smk"
include: "workflow/rules/sweep.smk"
include: "workflow/rules/longexposure.smk"
include: "workflow/rules/fits.smk"
include: "workflow/rules/figures.smk"
include: "workflow/rules/adaptive.smk"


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
        ADAPTIVE_FIGURES,
        MAGNITUDE_SCAN_TARGETS,
    default_target: True
