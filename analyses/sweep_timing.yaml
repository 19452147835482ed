# Timing run for the full Sec. 3 sweep: every defocus and gain of the default grid at one
# seeing (0.8"), 18 x 10 = 180 loops of 3000 iterations. The full sweep runs the same
# tasks at 22 seeing values, so its wall time is about 22x this run's sweep rule.
#   snakemake -j2 results/sweep.zarr --configfile analyses/sweep_timing.yaml
sweep:
  seeing_arcsec: {start: 0.8, stop: 0.8, num: 1}
