"""Snakemake script of rule ``bank_entry``: interaction and command matrix for one defocus."""

if __name__ == "__main__":
    smk = snakemake  # noqa: F821 (injected by Snakemake)
    from curvao.workflow.rulescript import prepare, rule_settings

    log = prepare(smk)  # threads pinned before NumPy is imported

    from curvao import store
    from curvao.config import parse_defocus_label
    from curvao.control.bank import make_bank_entry
    from curvao.control.interaction import isolated_weak_mode

    settings = rule_settings(smk)
    defocus_m = parse_defocus_label(smk.wildcards.defocus)
    system = store.open_store(smk.input.system).load()
    ds = make_bank_entry(system, settings, defocus_m)
    weak = isolated_weak_mode(ds["singular_values"].values, int(ds["modes_kept"]))
    if weak:
        log.warning("defocus %.3f m: %s", defocus_m, weak)
    ds.attrs.update(store.provenance(settings, "calibration"))
    store.write_store(ds, smk.output[0])
    log.info("defocus %.3f m: wrote %s", defocus_m, smk.output[0])
