"""The curvature wavefront sensor: Fresnel propagation, the sensor, photon noise."""
