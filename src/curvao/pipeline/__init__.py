"""The pipeline's stages, one subpackage each: :mod:`~curvao.pipeline.sweep` (Sec. 3: the
sweep, the long exposures, the fits), :mod:`~curvao.pipeline.adaptive` (Sec. 4: k3, the
scenario runs, the magnitude scan) and :mod:`~curvao.pipeline.instrument` (the calibration
summary of an instrument), beside the :mod:`~curvao.pipeline.runner` they share (the dask
cluster, the task runner, the loops of a stored system). Each stage holds its tasks, its
store layout and its fits; the rule scripts of ``workflow/`` call them.
"""
