"""Where curvao's dask processes listen, and TLS between client, scheduler and workers.

The LocalCluster is checked through the sockets its processes actually hold. The TLS
cluster is a scheduler and two workers started here with a CA and certificates made by
``openssl`` (the README's commands): the test sweep runs on it and gives the store of a
LocalCluster run, the Sec. 4 task runner reaches it with certificates from dask's
``DASK_DISTRIBUTED__COMM__TLS__*`` settings, and clients without a certificate of that
CA are refused.
"""

from __future__ import annotations

import ipaddress
import logging
import shutil
import socket
import ssl
from pathlib import Path
from urllib.parse import urlparse

import dask
import distributed  # noqa: F401  (its configuration defaults, before any dask.config.set)
import pytest

from curvao.config import (
    STAGE_SECTIONS,
    ConfigError,
    Settings,
    load_config,
    parse_settings,
    stage_hash,
    validate_config,
)
from curvao.pipeline.adaptive.tasks import run_k3_stage
from curvao.pipeline.runner.cluster import DASK_TLS, dask_env_name, make_client, scheduler_settings
from curvao.pipeline.runner.tasks import TaskRunner
from curvao.pipeline.sweep.tasks import run_sweep
from dask_processes import assert_matches_local_run, make_certificates, running_cluster
from paper_system import write_system_and_bank

REPO = Path(__file__).resolve().parents[1]
NO_DASK_TLS = {key: None for key in DASK_TLS.values()}
needs_openssl = pytest.mark.skipif(
    shutil.which("openssl") is None, reason="the openssl command makes the test certificates"
)


def _config(**sweep) -> dict:
    cfg = load_config(REPO / "config/config.yaml", REPO / "config/test.yaml")
    cfg["sweep"].update(sweep)
    return validate_config(cfg)


def _settings(**sweep) -> Settings:
    """The settings of :func:`_config`."""
    return parse_settings(_config(**sweep), validate=False)


def _security_keys(certs) -> dict:
    return {"ca_file": str(certs.ca), "cert_file": str(certs.cert), "key_file": str(certs.key)}


# ---------------------------------------------------------------------------------------
# the LocalCluster


def _listening(processes) -> set[tuple[int, str, int]]:
    """(pid, ip, port) of every listening internet socket of the processes."""
    import psutil

    return {
        (proc.pid, conn.laddr.ip, conn.laddr.port)
        for proc in processes
        for conn in proc.net_connections(kind="inet")
        if conn.status == psutil.CONN_LISTEN
    }


def _port(address: str) -> int:
    return int(urlparse(address).port)


def test_local_cluster_listens_on_loopback_only():
    """Every socket the LocalCluster's processes listen on (scheduler, dashboard, nannies,
    workers) is on 127.0.0.1; dask's own default put the dashboard on all interfaces."""
    import psutil

    me = psutil.Process()
    children_before = {p.pid for p in me.children(recursive=True)}
    before = _listening([me])
    client, cluster = make_client(1)
    try:
        children = [p for p in me.children(recursive=True) if p.pid not in children_before]
        sockets = _listening([me, *children]) - before
        workers = client.scheduler_info(n_workers=-1)["workers"]
        expected = {
            _port(cluster.scheduler_address),
            _port(cluster.dashboard_link),
            *(_port(address) for address in workers),
            *(_port(w["nanny"]) for w in workers.values()),
        }
    finally:
        client.close()
        cluster.close()
    assert len(workers) == 1 and children
    assert expected <= {port for _, _, port in sockets}, (expected, sockets)
    exposed = [s for s in sockets if not ipaddress.ip_address(s[1]).is_loopback]
    assert not exposed, f"listening beyond loopback: {exposed}"


# ---------------------------------------------------------------------------------------
# addresses and certificates, checked before anything runs


def test_security_keys_are_validated(tmp_path):
    (tmp_path / "ca.pem").write_text("x")
    with pytest.raises(ConfigError, match=r"'sweep\.security\.cert_file': missing"):
        _config(security={"ca_file": str(tmp_path / "ca.pem")})
    keys = {"ca_file": str(tmp_path / "ca.pem"), "cert_file": str(tmp_path / "no.pem")}
    with pytest.raises(ConfigError, match=r"'sweep\.security\.cert_file': .*no\.pem.* not a file"):
        _config(security={**keys, "key_file": str(tmp_path / "ca.pem")})
    with pytest.raises(ConfigError, match=r"'sweep\.security\.extra': unknown key"):
        _config(security={**keys, "extra": "x"})


def test_where_the_tasks_run_leaves_the_stage_hashes_alone(tmp_path):
    for name in ("ca.pem", "cert.pem", "key.pem"):
        (tmp_path / name).write_text("x")
    keys = {k: str(tmp_path / f"{k[:-5]}.pem") for k in ("ca_file", "cert_file", "key_file")}
    local = _config()
    remote = _config(scheduler_address="tls://10.1.2.3:8786", security=keys)
    assert {"sweep"} < set(STAGE_SECTIONS["adaptive"])
    for stage in STAGE_SECTIONS:
        assert stage_hash(remote, stage) == stage_hash(local, stage), stage


def test_tls_address_without_certificates_fails_before_any_work(tmp_path):
    settings = _settings(scheduler_address="tls://127.0.0.1:9")
    with dask.config.set(NO_DASK_TLS):
        with pytest.raises(ConfigError, match="no certificates are configured"):
            run_sweep(tmp_path / "s.zarr", tmp_path / "b.zarr", settings, tmp_path / "work.zarr")
        assert not (tmp_path / "work.zarr").exists()
        # the Sec. 4 stages stop before reading their inputs (which do not exist here)
        with pytest.raises(ConfigError, match="no certificates are configured"):
            run_k3_stage(tmp_path / "s", tmp_path / "b", tmp_path / "fits.zarr", settings)
        with pytest.raises(ConfigError, match="no certificates are configured"):
            make_client(1, "tls://127.0.0.1:9")


def test_certificates_need_a_tls_address_and_must_load(tmp_path):
    for name in ("ca.pem", "cert.pem", "key.pem"):
        (tmp_path / name).write_text("not a certificate")
    keys = {k: str(tmp_path / f"{k[:-5]}.pem") for k in ("ca_file", "cert_file", "key_file")}
    with pytest.raises(ConfigError, match="would not use them"):
        scheduler_settings(_settings(scheduler_address="tcp://10.1.2.3:8786", security=keys))
    with pytest.raises(ConfigError, match=r"sweep\.security\.ca_file/cert_file/key_file: cannot"):
        scheduler_settings(_settings(scheduler_address="tls://10.1.2.3:8786", security=keys))
    # a LocalCluster needs no certificates and ignores them
    assert scheduler_settings(_settings(security=keys)) == (None, None)


def test_dask_tls_settings_must_name_a_client_certificate(tmp_path):
    settings = _settings(scheduler_address="tls://127.0.0.1:9")
    with dask.config.set({**NO_DASK_TLS, "distributed.comm.tls.ca-file": str(tmp_path)}):
        with pytest.raises(ConfigError, match="DASK_DISTRIBUTED__COMM__TLS__CLIENT__CERT"):
            scheduler_settings(settings)


@pytest.mark.parametrize(
    ("address", "warns"),
    [
        ("tcp://192.0.2.7:8786", True),
        ("192.0.2.7:8786", True),  # dask's default scheme is tcp
        ("tcp://scheduler.example.org:8786", True),
        ("tcp://127.0.0.1:8786", False),
        ("tcp://localhost:8786", False),
        ("tcp://[::1]:8786", False),
    ],
)
def test_plain_tcp_beyond_loopback_warns(address, warns, monkeypatch, caplog):
    """make_client says why an unauthenticated remote scheduler is a risk (no connection
    is made: the client class is replaced by one that records its arguments)."""
    import dask.distributed

    made = []
    monkeypatch.setattr(dask.distributed, "Client", lambda *a, **k: made.append((a, k)))
    with caplog.at_level(logging.WARNING, logger="curvao.pipeline.runner.cluster"):
        make_client(1, address)
    assert made == [((address,), {"security": None, "timeout": 60})]
    warned = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert bool(warned) == warns, warned
    if warns:
        assert "without TLS" in warned[0] and "run code" in warned[0]


# ---------------------------------------------------------------------------------------
# a TLS cluster


@pytest.fixture(scope="module")
def tls_cluster(tmp_path_factory):
    """A TLS scheduler and two workers on 127.0.0.1, their certificates, and a stranger's
    (a certificate of another CA)."""
    if shutil.which("openssl") is None:
        pytest.skip("the openssl command makes the test certificates")
    folder = tmp_path_factory.mktemp("tls")
    certs = make_certificates(folder / "certs")
    stranger = make_certificates(folder / "stranger", "stranger")
    with running_cluster(folder, tls=certs) as cluster:
        cluster.certs, cluster.stranger = certs, stranger
        yield cluster


@needs_openssl
def test_sweep_over_tls_matches_a_local_run(tls_cluster, tmp_path, caplog):
    """Two tasks (one seeing value), one per worker; the reference has one worker."""
    cfg = _config()
    cfg["sweep"]["seeing_arcsec"]["num"] = 1
    root = tmp_path / "stores"
    write_system_and_bank(cfg, root)
    keys = _security_keys(tls_cluster.certs)
    remote = {**cfg, "sweep": {**cfg["sweep"], "scheduler_address": tls_cluster.address}}
    remote["sweep"]["security"] = keys
    remote = parse_settings(remote)
    assert tls_cluster.address.startswith("tls://")
    work = tmp_path / "tls_work.zarr"
    system, bank = root / "system.zarr", root / "bank.zarr"
    lines: list[str] = []
    with caplog.at_level(logging.WARNING, logger="curvao.pipeline.runner.cluster"):
        done = run_sweep(system, bank, remote, work, report=lines.append)
    assert done.all(), tls_cluster.log_tail()
    assert "2 workers of the cluster at tls://" in lines[0]
    assert not [r for r in caplog.records if r.name == "curvao.pipeline.runner.cluster"]
    assert_matches_local_run(root, cfg, remote, work, tmp_path, n_workers=1)


def _flat(tree: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[prefix + key] = value
    return out


@needs_openssl
def test_sec4_tasks_reach_the_tls_cluster_with_dask_environment_settings(tls_cluster):
    """With sweep.security null, the certificates come from dask's settings as its
    DASK_DISTRIBUTED__COMM__TLS__* environment variables give them."""
    certs = tls_cluster.certs
    env = {
        dask_env_name(DASK_TLS["tls_ca_file"]): str(certs.ca),
        dask_env_name(DASK_TLS["tls_client_cert"]): str(certs.cert),
        dask_env_name(DASK_TLS["tls_client_key"]): str(certs.key),
    }
    assert set(env) == {
        "DASK_DISTRIBUTED__COMM__TLS__CA_FILE",
        "DASK_DISTRIBUTED__COMM__TLS__CLIENT__CERT",
        "DASK_DISTRIBUTED__COMM__TLS__CLIENT__KEY",
    }
    settings = _settings(scheduler_address=tls_cluster.address)
    with dask.config.set(_flat(dask.config.collect_env(env))):
        scheduler = scheduler_settings(settings)
        assert scheduler[1] is not None and scheduler[1].tls_client_cert == str(certs.cert)
        lines: list[str] = []
        with TaskRunner(1, scheduler) as runner:
            out = runner.map(divmod, [(7, 2), (9, 4)], lines.append, str)
    assert out == [(3, 1), (2, 1)]
    assert len(lines) == 2


def _raw_tls_read(address: str, context: ssl.SSLContext) -> bytes:
    """The first bytes a dask server sends on a new TLS connection."""
    url = urlparse(address)
    with socket.create_connection((url.hostname, url.port), timeout=10) as raw:
        with context.wrap_socket(raw) as conn:
            return conn.recv(64)


@needs_openssl
def test_clients_without_a_certificate_of_the_cluster_are_refused(tls_cluster):
    from distributed import Client, Security

    certs, stranger = tls_cluster.certs, tls_cluster.stranger
    # TLS trusting the cluster's CA, no client certificate: the scheduler hangs up
    context = ssl.create_default_context(cafile=str(certs.ca))
    context.check_hostname = False
    with pytest.raises((ssl.SSLError, ConnectionError)):
        _raw_tls_read(tls_cluster.address, context)
    # the same with the cluster's certificate: the scheduler opens dask's handshake
    context.load_cert_chain(str(certs.cert), str(certs.key))
    assert b"compression" in _raw_tls_read(tls_cluster.address, context)
    # a dask client with a certificate of another CA, and one in plain TCP
    other = Security(
        tls_ca_file=str(certs.ca),
        tls_client_cert=str(stranger.cert),
        tls_client_key=str(stranger.key),
        require_encryption=True,
    )
    with pytest.raises(OSError, match="SSL"):  # an alert (unknown CA) or a hang-up
        Client(tls_cluster.address, security=other, timeout=5, set_as_default=False)
    plain = tls_cluster.address.replace("tls://", "tcp://")
    with pytest.raises(OSError):
        Client(plain, timeout=5, set_as_default=False)
    assert len(tls_cluster.probe.scheduler_info(n_workers=-1)["workers"]) == 2
