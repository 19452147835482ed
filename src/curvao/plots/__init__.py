"""Figures: the paper's, drawn from the pipeline's stores
(:mod:`~curvao.plots.sweep_figures`, :mod:`~curvao.plots.adaptive_figures`), and quick looks
at a system and its loops (:mod:`~curvao.plots.views`)."""

from curvao.plots.views import plot_influence_function, plot_psf, plot_pupil, plot_sweep_slice

__all__ = ["plot_influence_function", "plot_psf", "plot_pupil", "plot_sweep_slice"]
