# Stage: Sec. 4, the defocus adjusted during the loop.
#   k3:       Eq. 5 calibrated from the mirror-phase variance of loops at the Sec. 3 optimum
#             (needs fits.zarr: fits -> k3 -> adaptive), results/k3.zarr
#   adaptive: every scenario of adaptive.scenarios with the defocus adjusted and held,
#             results/adaptive.zarr
#   fig3-fig6 the paper's Figures 3-6, drawn from adaptive.zarr only (which records k3)
#   magnitude_scan: one scenario adjusted and held over star magnitudes and zero-point
#             readings (section magnitude_scan), results/magnitude_scan.zarr, and its figure
#             results/figures/magnitude_scan.png
# ADAPTIVE_FIGURES and MAGNITUDE_SCAN_TARGETS (common.smk) list what rule all needs of them.

rule k3:
    input:
        system="results/system.zarr",
        bank="results/bank.zarr",
        fits="results/fits.zarr",
    output:
        update(directory("results/k3.zarr")),
    benchmark:
        "logs/benchmarks/k3.tsv"
    params:
        config_hash=HASH["k3"],
    log:
        "logs/k3.log",
    threads: lambda wildcards: workflow.cores
    script:
        "../scripts/build_k3.py"


rule adaptive:
    input:
        system="results/system.zarr",
        bank="results/bank.zarr",
        fits="results/fits.zarr",
        k3="results/k3.zarr",
        seeing_files=adaptive_seeing_files,
    output:
        update(directory("results/adaptive.zarr")),
    benchmark:
        "logs/benchmarks/adaptive.tsv"
    params:
        config_hash=HASH["adaptive"],
    log:
        "logs/adaptive.log",
    threads: lambda wildcards: workflow.cores
    script:
        "../scripts/run_adaptive.py"


rule magnitude_scan:
    input:
        system="results/system.zarr",
        bank="results/bank.zarr",
        fits="results/fits.zarr",
        k3="results/k3.zarr",
        seeing_files=adaptive_seeing_files,
    output:
        update(directory("results/magnitude_scan.zarr")),
    params:
        config_hash=HASH["magnitude_scan"],
    log:
        "logs/magnitude_scan.log",
    benchmark:
        "logs/benchmarks/magnitude_scan.tsv"
    threads: lambda wildcards: workflow.cores
    script:
        "../scripts/run_adaptive.py"


rule magnitude_scan_figure:
    input:
        scan="results/magnitude_scan.zarr",
    output:
        png=report(
            "results/figures/magnitude_scan.png",
            caption="../report/magnitude_scan.rst",
            category="Section 4",
        ),
        pdf="results/figures/magnitude_scan.pdf",
    log:
        "logs/figures/magnitude_scan.log",
    benchmark:
        "logs/benchmarks/figures/magnitude_scan.tsv"
    threads: 1
    script:
        "../scripts/plot_magnitude_scan.py"


rule section4_figure:
    input:
        adaptive="results/adaptive.zarr",
    output:
        png=report(
            "results/figures/fig{number}.png",
            caption="../report/section4_figure.rst",
            category="Section 4",
        ),
        pdf="results/figures/fig{number}.pdf",
    wildcard_constraints:
        number="[3-6]",
    benchmark:
        "logs/benchmarks/figures/fig{number}.tsv"
    log:
        "logs/figures/fig{number}.log",
    threads: 1
    script:
        "../scripts/plot_adaptive.py"
