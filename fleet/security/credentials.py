"""Credentials and Zenoh configs of a secured fleet, written into one directory.

Layout of a material directory (``fleet security init DIR``, or ``RUN_DIR/security`` of
``fleet up``)::

    ca.pem  ca.key                 the fleet CA (keep ca.key offline in a real deployment)
    certs/<principal>.pem|.key     one certificate per process (CN = principal)
    <principal>.json5              that process's Zenoh config (pass it with --zenoh-config)
    router.<name>.json5            a router's config: TLS listener, mutual TLS, the ACL
    users.txt                      (usrpwd only) the routers' user:password dictionary

With ``auth="tls"`` every link is TLS with mutual authentication (the router accepts only
certificates signed by the fleet CA, and only TLS links: ``transport.link.protocols``), and the
ACL's subjects are certificate common names. With ``auth="usrpwd"`` links stay TCP and the ACL's
subjects are user names (authentication without encryption: the lighter alternative for a
trusted network).
"""

from __future__ import annotations

import json
import os
import secrets
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from fleet.contract import link_profiles
from fleet.security import acl, pki

Auth = Literal["tls", "usrpwd"]


@dataclass(frozen=True)
class Material:
    """A written material directory; :meth:`client_config` names each process's file."""

    directory: Path
    fleet: str
    auth: Auth

    def config_path(self, principal: str) -> Path:
        return self.directory / f"{principal}.json5"

    def cert(self, principal: str) -> pki.CertFiles:
        certs = self.directory / "certs"
        return pki.CertFiles(principal, certs / f"{principal}.pem", certs / f"{principal}.key")

    @property
    def ca(self) -> pki.Authority:
        return pki.Authority(self.directory / "ca.pem", self.directory / "ca.key")


def _tls(material: Material, principal: str, *, listen: bool) -> dict[str, Any]:
    cert = material.cert(principal)
    section: dict[str, Any] = {
        "root_ca_certificate": str(material.ca.cert), "enable_mtls": True,
        "connect_certificate": str(cert.cert), "connect_private_key": str(cert.key),
        "close_link_on_expiration": True,
    }
    if listen:
        section |= {"listen_certificate": str(cert.cert), "listen_private_key": str(cert.key)}
    return section


def _password(material: Material, principal: str) -> str:
    for line in (material.directory / "users.txt").read_text().splitlines():
        user, _, password = line.partition(":")
        if user == principal:
            return password
    raise KeyError(principal)


def _write(path: Path, config: dict[str, Any]) -> Path:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as out:
        json.dump(config, out, indent=2)
        out.write("\n")
    return path


def client_config(material: Material, principal: str, connect: Iterable[str]) -> dict[str, Any]:
    config: dict[str, Any] = {
        "mode": "client", "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": False}},
    }
    if material.auth == "tls":
        config["transport"] = {"link": {"protocols": ["tls"],
                                        "tls": _tls(material, principal, listen=False)}}
    else:
        config["transport"] = {"auth": {"usrpwd": {
            "user": principal, "password": _password(material, principal)}}}
    return config


def router_config(material: Material, principal: str, principals: Iterable[str],
                  listen: Iterable[str], connect: Iterable[str] = (),
                  link: link_profiles.LinkType = "lan") -> dict[str, Any]:
    """A router that admits only ``principals`` (and its mesh peers) under the fleet ACL;
    ``link``: the transport settings of the links it meshes over (``link_profiles``)."""
    admitted = [*principals]
    config: dict[str, Any] = {
        "mode": "router", "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": False}},
        "access_control": acl.access_control(material.fleet, admitted, material.auth),
    }
    if material.auth == "tls":
        config["transport"] = {"link": {"protocols": ["tls"],
                                        "tls": _tls(material, principal, listen=True)}}
    else:
        config["transport"] = {"auth": {"usrpwd": {
            "user": principal, "password": _password(material, principal),
            "dictionary_file": str(material.directory / "users.txt")}}}
    return link_profiles.apply(config, link)


def create(directory: Path, fleet: str, principals: Iterable[str], auth: Auth = "tls",
           hosts: dict[str, list[str]] | None = None) -> Material:
    """A new CA (replacing any old one) and a credential for every principal; ``hosts``:
    extra DNS names (or IP addresses) a principal's certificate is valid for (a router's)."""
    names = list(dict.fromkeys(principals))
    for name in names:
        acl.grants(fleet, name)  # validates the principal
    directory.mkdir(parents=True, exist_ok=True)
    material = Material(directory, fleet, auth)
    authority = pki.create_authority(directory)
    for name in names:
        pki.issue(authority, name, directory / "certs", hosts=(hosts or {}).get(name, ()))
    if auth == "usrpwd":
        lines = [f"{name}:{secrets.token_urlsafe(18)}" for name in names]
        fd = os.open(directory / "users.txt", os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as out:
            out.write("\n".join(lines) + "\n")
    return material


def write_client(material: Material, principal: str, connect: Iterable[str]) -> Path:
    return _write(material.config_path(principal), client_config(material, principal, connect))


def write_router(material: Material, principal: str, principals: Iterable[str],
                 listen: Iterable[str], connect: Iterable[str] = (),
                 link: link_profiles.LinkType = "lan") -> Path:
    return _write(material.config_path(principal),
                  router_config(material, principal, principals, listen, connect, link))


def write_configs(material: Material, principals: Iterable[str], *, router: str,
                  listen: list[str], connect_to: list[str],
                  mesh_connect: Iterable[str] = (),
                  link: link_profiles.LinkType = "lan") -> dict[str, Path]:
    """Write ``router``'s config and every other principal's client config (connecting to
    ``connect_to``); returns principal → config file."""
    names = list(dict.fromkeys(principals))
    written = {router: _write(material.config_path(router), router_config(
        material, router, names, listen, mesh_connect, link))}
    for name in names:
        if name != router and not name.startswith("router."):
            written[name] = _write(material.config_path(name),
                                   client_config(material, name, connect_to))
    return written
