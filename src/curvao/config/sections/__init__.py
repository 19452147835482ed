"""The configuration model: one pydantic model per section of the configuration, their
keys' defaults, types, units and ranges, and the checks between keys
(:class:`~curvao.config.sections.root.Settings` is the whole)."""
