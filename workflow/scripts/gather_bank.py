"""Snakemake script of rule ``bank``: gather the per-defocus entries into one bank store."""

if __name__ == "__main__":
    smk = snakemake  # noqa: F821 (injected by Snakemake)
    from curvao.snakemake.rulescript import prepare, rule_settings

    log = prepare(smk)  # threads pinned before NumPy is imported

    from curvao import store
    from curvao.control.bank import gather_bank

    entries = [store.open_store(path) for path in smk.input]
    ds = gather_bank(entries)
    ds.attrs.update(store.provenance(rule_settings(smk), "bank"))
    store.write_store(ds, smk.output[0])
    log.info("gathered %d entries into %s", len(entries), smk.output[0])
