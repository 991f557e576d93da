"""A vehicle's checkpoint: its engine snapshot, its ingest order and the stream sequence covered.

Layout (our call): ``b"BECK"``, a 4-byte little-endian header length, the header (UTF-8
JSON), then the engine snapshot of :func:`busenergy.engine.snapshot.snapshot_engine`
(without the running trip's profile: that goes once per profile to the group's profile
bucket, by digest, so a new owner restores the very profile the trip started with even
after the route's profile was updated). The header::

    {"v": 1, "vehicle_id": "bus7", "seq": 1234, "has_drivetrain": true,
     "last_seen": 1.7e9, "sequencer": {...}, "profile": "<sha-256 or empty>"}

``seq`` is the stream sequence the checkpoint covers: every message of the vehicle up
to it is in the state, none after it. A checkpoint is taken only while the vehicle's
reorder buffer is empty, so the ingest order is the few numbers of ``sequencer``.
"""

from __future__ import annotations

import json
import math
import struct
import sys
from array import array
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

from busenergy.errors import BusEnergyError
from busenergy.profiles import ProfileLookup
from busenergy.service.ingest import OrderSettings, Sequencer

MAGIC = b"BECK"
VERSION = 1
_LEN = struct.Struct("<I")


class CheckpointError(BusEnergyError, ValueError):
    """A checkpoint that cannot be read: not one, another version, or truncated."""


def sequencer_state(seq: Sequencer) -> dict[str, Any]:
    """The ordering state of a vehicle whose reorder buffer is empty."""
    if seq.held:
        raise ValueError("a sequencer holding batches cannot be checkpointed; wait until it drains")
    return {
        "boot_id": seq.boot_id,
        "next_seq": seq.next_seq,
        "old_boots": list(seq._old_boots),
        "skipped": list(seq._skipped),
        "joining": seq._joining,
        "skipped_total": seq.skipped_total,
    }


def sequencer_from_state(state: dict[str, Any], settings: OrderSettings) -> Sequencer:
    """A sequencer in the state :func:`sequencer_state` saved."""
    seq = Sequencer(settings)
    seq.boot_id = state["boot_id"]
    seq.next_seq = int(state["next_seq"])
    seq._old_boots = OrderedDict((str(b), None) for b in state["old_boots"])
    seq._skipped = OrderedDict((int(s), None) for s in state["skipped"])
    seq._joining = bool(state["joining"])
    seq.skipped_total = int(state["skipped_total"])
    return seq


@dataclass(frozen=True)
class Checkpoint:
    """A decoded checkpoint.

    Attributes
    ----------
    vehicle_id : str
        The vehicle.
    seq : int
        Stream sequence covered [1].
    has_drivetrain : bool
        The engine's mode.
    last_seen : float
        When its last batch arrived (UNIX epoch) [s].
    sequencer : dict
        :func:`sequencer_state`.
    snapshot : bytes
        The engine snapshot.
    profile : str
        Digest of the running trip's profile (in the group's profile bucket), ``""``.
    """

    vehicle_id: str
    seq: int
    has_drivetrain: bool
    last_seen: float
    sequencer: dict[str, Any]
    snapshot: bytes
    profile: str = ""

    def encode(self) -> bytes:
        """The checkpoint as stored."""
        header = json.dumps(
            {
                "v": VERSION,
                "vehicle_id": self.vehicle_id,
                "seq": self.seq,
                "has_drivetrain": self.has_drivetrain,
                "last_seen": self.last_seen if math.isfinite(self.last_seen) else None,
                "sequencer": self.sequencer,
                "profile": self.profile,
            },
            separators=(",", ":"),
        ).encode()
        return MAGIC + _LEN.pack(len(header)) + header + self.snapshot

    @classmethod
    def decode(cls, data: bytes) -> Checkpoint:
        """Read a stored checkpoint; :class:`CheckpointError` says what is wrong."""
        if len(data) < 8 or data[:4] != MAGIC:
            raise CheckpointError("not a busenergy checkpoint (no BECK magic); delete the key")
        (n,) = _LEN.unpack_from(data, 4)
        if 8 + n > len(data):
            raise CheckpointError("checkpoint truncated; delete the key to start the vehicle anew")
        try:
            h = json.loads(data[8 : 8 + n])
            if h.get("v") != VERSION:
                raise CheckpointError(
                    f"checkpoint format {h.get('v')!r}, this version reads {VERSION}; "
                    "run workers of one version per group"
                )
            last_seen = h["last_seen"]
            return cls(
                vehicle_id=str(h["vehicle_id"]),
                seq=int(h["seq"]),
                has_drivetrain=bool(h["has_drivetrain"]),
                last_seen=math.nan if last_seen is None else float(last_seen),
                sequencer=dict(h["sequencer"]),
                snapshot=bytes(data[8 + n :]),
                profile=str(h.get("profile", "")),
            )
        except (ValueError, KeyError, TypeError) as exc:
            if isinstance(exc, CheckpointError):
                raise
            raise CheckpointError(f"checkpoint header malformed ({exc}); delete the key") from None


_TABLES = ("psi_drive_kwh_kg", "time_s", "aux_energy_kwh", "aux_at_point_kwh")


def encode_lookup(lookup: ProfileLookup) -> bytes:
    """A profile's lookup tables as stored in the group's profile bucket (by digest):
    ``b"BEPL"``, a header length, a JSON header (the scalars, the tables' lengths), then
    the four tables as little-endian float64, exact."""
    header = json.dumps(
        {
            "step_m": repr(lookup.step_m),
            "aux_step_s": repr(lookup.aux_step_s),
            "aux_power_mean_w": repr(lookup.aux_power_mean_w),
            "n": [len(getattr(lookup, name)) for name in _TABLES],
        }
    ).encode()
    parts = [b"BEPL", _LEN.pack(len(header)), header]
    for name in _TABLES:
        a = array("d", getattr(lookup, name))
        if sys.byteorder == "big":
            a.byteswap()
        parts.append(a.tobytes())
    return b"".join(parts)


def decode_lookup(data: bytes) -> ProfileLookup:
    """The inverse of :func:`encode_lookup`; :class:`CheckpointError` when malformed."""
    try:
        if data[:4] != b"BEPL":
            raise ValueError("no BEPL magic")
        (n,) = _LEN.unpack_from(data, 4)
        h = json.loads(data[8 : 8 + n])
        pos = 8 + n
        tables: dict[str, list[float]] = {}
        for name, length in zip(_TABLES, h["n"], strict=True):
            a = array("d")
            a.frombytes(data[pos : pos + 8 * int(length)])
            if len(a) != int(length):
                raise ValueError("truncated")
            if sys.byteorder == "big":
                a.byteswap()
            tables[name] = a.tolist()
            pos += 8 * int(length)
        return ProfileLookup(
            step_m=float(h["step_m"]),
            aux_step_s=float(h["aux_step_s"]),
            aux_power_mean_w=float(h["aux_power_mean_w"]),
            **tables,
        )
    except (ValueError, KeyError, TypeError, struct.error) as exc:
        raise CheckpointError(f"stored profile tables malformed ({exc})") from None
