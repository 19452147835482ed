# Stage: figures. The paper's figures, drawn only from the stores of the earlier stages.


rule fig2:
    input:
        sweep="results/sweep.zarr",
        fits="results/fits.zarr",
    output:
        png=report(
            "results/figures/fig2.png",
            caption="../report/fig2.rst",
            category="Section 3",
        ),
        pdf="results/figures/fig2.pdf",
    benchmark:
        "logs/benchmarks/figures/fig2.tsv"
    log:
        "logs/figures/fig2.log",
    threads: 1
    script:
        "../scripts/plot_fig2.py"
