"""What curvao adds to Snakemake: start-up hooks and the rule scripts' common start."""
