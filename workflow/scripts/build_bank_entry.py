"""Snakemake script of rule ``bank_entry``: interaction and command matrix for one defocus."""

if __name__ == "__main__":
    smk = snakemake  # noqa: F821 (injected by Snakemake)
    from curvao.snakemake.rulescript import prepare, rule_settings

    log = prepare(smk)  # threads pinned before NumPy is imported

    from curvao import store
    from curvao.config import parse_defocus_label
    from curvao.control.bank import make_bank_entry

    settings = rule_settings(smk)
    defocus_m = parse_defocus_label(smk.wildcards.defocus)
    system = store.open_store(smk.input.system).load()
    ds = make_bank_entry(system, settings, defocus_m)
    ds.attrs.update(store.provenance(settings, "calibration"))
    store.write_store(ds, smk.output[0])
    log.info(
        "defocus %.3f m: %d modes kept, condition number %.1f; wrote %s",
        defocus_m,
        int(ds["modes_kept"]),
        float(ds["condition_number"]),
        smk.output[0],
    )
