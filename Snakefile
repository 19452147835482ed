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
# workflow/rules/common.smk reads and checks it; each stage has its own rule file.

from curvao.config import DEFAULT_CONFIG


configfile: str(DEFAULT_CONFIG)


include: "workflow/rules/common.smk"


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
