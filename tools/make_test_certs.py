#!/usr/bin/env python3
"""Make a throw-away certificate authority and one certificate per device with ``openssl``.

Every device certificate carries its device name as the subject common name (CN), which is what
Zenoh's access control matches with ``cert_common_names``, and the subject alternative names the
TLS peer checks against the address it dialled (``IP:127.0.0.1`` and ``DNS:localhost`` by
default; add the cell's real host names with ``--san``). Certificates are usable for both TLS
roles (serverAuth and clientAuth): a Zenoh peer may accept or open the link.

    python tools/make_test_certs.py OUT_DIR                       # the default cell devices
    python tools/make_test_certs.py OUT_DIR --device tracker2 --san DNS:cell1.example
    python tools/make_test_certs.py OUT_DIR --rogue operator1     # same CN, signed by another CA

Writes ``OUT_DIR/ca.pem`` (give it to every device), ``OUT_DIR/ca-key.pem`` (keep offline),
``OUT_DIR/<device>.pem`` and ``OUT_DIR/<device>-key.pem`` (install on that device only), and for
``--rogue NAME`` a second CA ``rogue-ca.pem`` with ``rogue-NAME.pem``/``rogue-NAME-key.pem``.
Private keys are written with mode 0600. This is for tests and first deployments: a production
cell should use its site's PKI. Never commit the output.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

# The devices of one cell, named as docs/security.md and configs/security/ name them.
DEFAULT_DEVICES = ("service", "tracker1", "robot-driver", "operator1", "viewer1", "ros2-router")
DEFAULT_SANS = ("DNS:localhost", "IP:127.0.0.1")
OPENSSL = shutil.which("openssl") or "/usr/bin/openssl"


@dataclass(frozen=True)
class DeviceCertificate:
    """Paths of one device's certificate and private key."""

    name: str
    certificate: Path
    private_key: Path


def _openssl(*args: str | os.PathLike[str]) -> None:
    result = subprocess.run([OPENSSL, *map(str, args)], capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise RuntimeError(f"openssl {args[0]} failed: {result.stderr.strip()}")


def _new_key(path: Path) -> None:
    # EC P-256 in PKCS#8: accepted by rustls (Zenoh's TLS) and quick to generate.
    _openssl("genpkey", "-algorithm", "EC", "-pkeyopt", "ec_paramgen_curve:P-256", "-out", path)
    path.chmod(0o600)


def make_ca(out_dir: Path, name: str = "ca", days: int = 30) -> tuple[Path, Path]:
    """Create a self-signed CA; returns (certificate, private key)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    cert, key = out_dir / f"{name}.pem", out_dir / f"{name}-key.pem"
    _new_key(key)
    _openssl(
        "req", "-x509", "-new", "-key", key, "-out", cert, "-days", str(days), "-sha256",
        "-subj", f"/O=skillcell/CN=skillcell {name}",
        "-addext", "basicConstraints=critical,CA:TRUE",
        "-addext", "keyUsage=critical,keyCertSign,cRLSign",
        "-addext", "subjectKeyIdentifier=hash",
    )  # fmt: skip
    return cert, key


def make_device(
    out_dir: Path,
    name: str,
    ca_cert: Path,
    ca_key: Path,
    sans: tuple[str, ...] = DEFAULT_SANS,
    days: int = 30,
    file_stem: str | None = None,
) -> DeviceCertificate:
    """Create a key and a CA-signed certificate with CN=name and the given SANs."""
    stem = file_stem or name
    cert, key = out_dir / f"{stem}.pem", out_dir / f"{stem}-key.pem"
    _new_key(key)
    with tempfile.TemporaryDirectory() as scratch:
        csr, ext = Path(scratch) / "req.csr", Path(scratch) / "ext.cnf"
        _openssl("req", "-new", "-key", key, "-out", csr, "-subj", f"/O=skillcell/CN={name}")
        ext.write_text(
            "basicConstraints=critical,CA:FALSE\n"
            "keyUsage=critical,digitalSignature\n"
            "extendedKeyUsage=serverAuth,clientAuth\n"
            "authorityKeyIdentifier=keyid\n"
            f"subjectAltName={','.join(sans)}\n"
        )
        _openssl(
            "x509", "-req", "-in", csr, "-CA", ca_cert, "-CAkey", ca_key, "-CAcreateserial",
            "-out", cert, "-days", str(days), "-sha256", "-extfile", ext,
        )  # fmt: skip
    # openssl leaves a serial file next to the CA; it is bookkeeping, not a secret.
    return DeviceCertificate(name, cert, key)


def make_cell_certificates(
    out_dir: Path,
    devices: tuple[str, ...] = DEFAULT_DEVICES,
    sans: tuple[str, ...] = DEFAULT_SANS,
    rogue: tuple[str, ...] = (),
    days: int = 30,
) -> dict[str, DeviceCertificate]:
    """CA plus one certificate per device; ``rogue`` names get look-alikes from a foreign CA.

    Returns the device certificates by name; rogue ones are keyed ``rogue-<name>``.
    """
    ca_cert, ca_key = make_ca(out_dir, "ca", days)
    made = {name: make_device(out_dir, name, ca_cert, ca_key, sans, days) for name in devices}
    if rogue:
        rogue_cert, rogue_key = make_ca(out_dir, "rogue-ca", days)
        for name in rogue:
            made[f"rogue-{name}"] = make_device(
                out_dir, name, rogue_cert, rogue_key, sans, days, file_stem=f"rogue-{name}"
            )
    return made


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out_dir", type=Path, help="folder for the CA and device files")
    parser.add_argument(
        "--device", action="append", default=None, metavar="NAME",
        help=f"device name = certificate CN (repeatable; default: {' '.join(DEFAULT_DEVICES)})",
    )  # fmt: skip
    parser.add_argument(
        "--san", action="append", default=[], metavar="TYPE:VALUE",
        help="extra subject alternative name, e.g. DNS:cell1.example or IP:10.0.0.5",
    )  # fmt: skip
    parser.add_argument(
        "--rogue", action="append", default=[], metavar="NAME",
        help="also make a certificate with this CN signed by a foreign CA (for negative tests)",
    )  # fmt: skip
    parser.add_argument("--days", type=int, default=30, help="validity in days (default 30)")
    args = parser.parse_args(argv)
    devices = tuple(args.device) if args.device else DEFAULT_DEVICES
    try:
        made = make_cell_certificates(
            args.out_dir, devices, DEFAULT_SANS + tuple(args.san), tuple(args.rogue), args.days
        )
    except RuntimeError as error:
        print(f"make_test_certs: {error}", file=sys.stderr)
        return 1
    print(f"CA: {args.out_dir / 'ca.pem'}")
    for device in made.values():
        print(f"{device.name}: {device.certificate} {device.private_key}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
