"""Turbulence: Kolmogorov phase screens and the Sec. 4 seeing sequences."""
