"""Which network a run uses (namespaces or loopback), with which impairment engine, at which addresses."""

from __future__ import annotations

import dataclasses
import ipaddress

from ..errors import RigError
from ..rig import Host, RigProfile
from .config import RigRunConfig
from .netns import (
    netem_available,
    netns_refusal,
    remove_stale_namespaces,
)


def effective_profile(rig: RigProfile, plant_addr: str, ctrl_addr: str) -> RigProfile:
    plant = dataclasses.replace(rig.plant, address=plant_addr)
    ctrl = dataclasses.replace(rig.controller, address=ctrl_addr)
    return dataclasses.replace(rig, plant=plant, controller=ctrl)


def loopback_addresses(plant: Host, ctrl: Host) -> tuple[str, str]:

    pa = plant.address if ipaddress.ip_address(plant.address).is_loopback else "127.0.0.1"
    ca = ctrl.address if ipaddress.ip_address(ctrl.address).is_loopback else "127.0.0.1"
    if ipaddress.ip_address(pa).version != 4:
        pa = "127.0.0.1"
    if ipaddress.ip_address(ca).version != 4:
        ca = "127.0.0.1"
    if (pa, plant.port) == (ca, ctrl.port):
        ca = "127.0.0.2"
    return pa, ca



def choose_network(cfg: RigRunConfig, notes: list[str]) -> tuple[str, str]:
    """Returns (network, engine): network "netns"/"loopback", engine "none"/"netem"/"bridge"."""
    network = cfg.network
    if network in ("auto", "netns"):
        refusal = netns_refusal()
        if refusal is not None:
            if network == "netns":
                raise RigError(f"--network netns: {refusal}")
            notes.append(f"network namespaces unavailable ({refusal}): fell back to loopback")
            network = "loopback"
        else:
            network = "netns"
            stale = remove_stale_namespaces()
            if stale:
                notes.append(f"removed namespaces left by killed runs: {', '.join(stale)}")
    if network == "loopback":
        if not cfg.impairment.is_none:
            notes.append("impairment NOT applied: it needs network namespaces (loopback run)")
        return network, "none"
    if cfg.impairment.is_none:
        return network, "none"
    if cfg.impair_engine in ("auto", "netem"):
        ok, why = netem_available()
        if ok and cfg.impairment.netem_can:
            return network, "netem"
        if cfg.impair_engine == "netem":
            raise RigError(f"--impair-engine netem: {why or 'netem has no spike model'}")
        notes.append(f"netem unavailable ({why or 'spikes requested'}): using the userspace impairment bridge")
    return network, "bridge"
