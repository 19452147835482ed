"""Snakemake script of rule ``system``: the optical system store from the configuration."""

if __name__ == "__main__":
    smk = snakemake  # noqa: F821 (injected by Snakemake)
    from curvao.snakemake.rulescript import prepare, rule_settings

    log = prepare(smk)  # threads pinned before NumPy is imported

    from curvao import store
    from curvao.system import make_system_dataset

    settings = rule_settings(smk)
    ds = make_system_dataset(settings)
    ds.attrs.update(store.provenance(settings, "system"))
    store.write_store(ds, smk.output[0])
    log.info("wrote %s", smk.output[0])
