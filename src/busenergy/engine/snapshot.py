"""Exact snapshots of one vehicle's engine: checkpoint it as bytes, restore it elsewhere.

:func:`snapshot_engine` turns a :class:`~busenergy.engine.vehicle.VehicleEngine` into
bytes; :func:`restore_engine` builds a new engine from them that goes on to the very same
numbers (bit for bit) as the engine never interrupted, given the same routes, settings
and store state. The state is the cleaner's (its counters included), the trip
detector's, the running trip's (filters, anchors, flags, recorder) and the completed
trips not yet drained. The filters' steppers hold no state of their own: they are
rebuilt from the settings, and their (theta, P) live in the running trip.

Format (our call; an explicit schema, no pickle), all numbers little-endian::

    offset  size  field
    0       4     magic b"BESN"
    4       2     format version (FORMAT_VERSION)
    6       2     flags: bit 0 = body compressed with zlib
    8       4     length of the stored body in bytes
    12      4     CRC-32 of the stored body
    16      ...   body

The body (after decompression) is a 4-byte header length, the header (UTF-8 JSON: every
scalar of the state, floats written with ``repr`` and so exact, NaN and infinities
included) and then the arrays the header's ``blobs`` lists (name, type ``f`` float32 or
``d`` float64, count, encoding), back to back: the recorder's four float32 arrays, the
cleaner's rate window and, only when asked for, the running trip's profile tables.
Encoding ``raw`` is the values' little-endian bytes; ``xs`` (used with compression) XORs
each value's bits with the previous value's and groups the bytes by significance, which
turns the recorder's slowly growing series into runs zlib packs well (exact, reversible).
A format change that an older reader would misread gets a new FORMAT_VERSION.

**Profiles.** The running trip's profile is named by route, kind and the SHA-256 of its
lookup tables (:func:`profile_digest`), not copied: a restored trip must use the *same*
profile it started with, though the store may hold a newer one by then. Restoring looks
for it in the profile cache, then in the store (newest of its kind), then asks
``profile_source`` (e.g. a store's history, a key-value bucket of profiles by digest);
a snapshot taken with ``embed_profile=True`` carries the tables itself (larger, see
docs/design.md). When none has it, :class:`~busenergy.errors.SnapshotError` says so.

Everything that can be wrong with the bytes (not a snapshot, another format version,
truncated, corrupt, other settings, unknown routes, a profile that cannot be found)
raises :class:`~busenergy.errors.SnapshotError`; a half-restored engine is never
returned.
"""

from __future__ import annotations

import hashlib
import json
import struct
import sys
import weakref
import zlib
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from busenergy.engine.learning import Learner, RouteProfiles
from busenergy.engine.settings import EngineSettings
from busenergy.engine.vehicle import VehicleEngine, _Trip
from busenergy.errors import BusEnergyError, SnapshotError
from busenergy.profiles import ProfileLookup, TripRecord
from busenergy.records import TripSummary
from busenergy.routes.config import Route, RouteSet

#: Magic bytes every snapshot starts with.
MAGIC = b"BESN"
#: Version of the format this module writes and reads (3: the engine's recent state and the
#: running trip's prior aux gain ``gain0``, issue 12; the running trip's battery-only
#: standstill split ``stand_e_j`` ... ``prev_psi_a_kwh`` and charging state, issue 8; 4: the
#: running trip's reference mass ``mass_ref_kg``, issue 12 point 1; the engine's last
#: ambient temperature and the running trip's context pace ``pace0`` and ``ambient_c``,
#: issue 12 points 4-5; the running trip's path matching state ``paths``, its trackers and
#: candidate routes, issue 12 point 8; the running trip's interval tables and the
#: projections at the points it reached, ``int_lo`` ... ``int_next``, issue 12 point 6).
#: 5: the engine's bellow calibration ``bellows`` and departure window ``bellow_window``,
#: the running trip's departure pressure ``bellow``, issue 12 point 2; version 4 snapshots
#: are read too (they had no bellows: the defaults).
FORMAT_VERSION = 5
#: Older format versions this module still reads.
READABLE_VERSIONS = (4, 5)
#: EngineSettings fields newer than format version 4: left out of the settings digest at
#: their default values, so a version 4 snapshot restores with today's default settings.
_NEWER_SETTINGS = ("bellow_mass", "bellow_window_s", "bellow_min_trips")
#: Flag bit: the body is zlib-compressed.
FLAG_ZLIB = 1
_PREFIX = struct.Struct("<4sHHII")
_U32 = struct.Struct("<I")
_ITEM_SIZE = {"f": 4, "d": 8}
_BIG_ENDIAN = sys.byteorder == "big"

#: ``profile_source(route_id, kind, digest)``: the lookup tables of that profile, or None.
ProfileSource = Callable[[str, str, str], ProfileLookup | None]

_digests: dict[int, tuple[weakref.ref[ProfileLookup], str]] = {}


@dataclass(frozen=True)
class SnapshotInfo:
    """What a snapshot holds, read from its header alone (no engine is built).

    Attributes
    ----------
    format_version : int
        Format version of the bytes [1].
    vehicle_id : str
        The bus.
    time_s : float
        Time of the last sample the engine accepted (NaN before the first) [s].
    samples : int
        Samples the engine's cleaner was given, accepted or not [1].
    trip_id : str
        The running trip, ``""`` when none runs.
    completed_trips : int
        Completed trips not yet drained [1].
    size_bytes : int
        Length of the snapshot [bytes].
    has_drivetrain : bool
        Whether the engine had drive-train data (what :func:`restore_engine` needs).
    meta : dict
        What the caller passed as ``meta`` to :func:`snapshot_engine` (e.g. the last
        stream sequence the snapshot covers), ``{}`` when nothing.
    """

    format_version: int
    vehicle_id: str
    time_s: float
    samples: int
    trip_id: str
    completed_trips: int
    size_bytes: int
    has_drivetrain: bool = True
    meta: dict[str, Any] = field(default_factory=dict)


# ---------------------------------------------------------------------- digests
def profile_digest(lookup: ProfileLookup) -> str:
    """SHA-256 (hex) of a profile's lookup tables: what a trip's numbers depend on.

    Cached per lookup object (a profile's lookup is built once), so a snapshot of a
    running trip costs the hash once per profile.
    """
    key = id(lookup)
    hit = _digests.get(key)
    if hit is not None and hit[0]() is lookup:
        return hit[1]
    h = hashlib.sha256()
    h.update(struct.pack("<ddd", lookup.step_m, lookup.aux_step_s, lookup.aux_power_mean_w))
    for table in _lookup_tables(lookup):
        h.update(_U32.pack(len(table)))
        h.update(_array_bytes(array("d", table)))
    digest = h.hexdigest()
    _digests[key] = (weakref.ref(lookup, _forget(key)), digest)
    return digest


def _forget(key: int) -> Callable[[weakref.ref[ProfileLookup]], None]:
    def forget(_ref: weakref.ref[ProfileLookup]) -> None:
        _digests.pop(key, None)

    return forget


_settings_digests: dict[int, tuple[EngineSettings, str]] = {}


def settings_digest(settings: EngineSettings) -> str:
    """SHA-256 (hex, first 16 bytes) of the settings, as a snapshot records them (cached
    per settings object: an engine's settings live as long as it)."""
    hit = _settings_digests.get(id(settings))
    if hit is not None and hit[0] is settings:
        return hit[1]
    data = settings.to_dict()
    defaults = EngineSettings()
    for name in _NEWER_SETTINGS:
        if data[name] == getattr(defaults, name):
            del data[name]
    text = json.dumps(data, sort_keys=True)
    digest = hashlib.sha256(text.encode()).hexdigest()[:32]
    if len(_settings_digests) >= 256:
        _settings_digests.clear()
    _settings_digests[id(settings)] = (settings, digest)  # held: the id stays unique
    return digest


_route_digests: dict[tuple[int, ...], tuple[list[Route], str]] = {}


def _routes_digest(routes: list[Route]) -> str:
    """SHA-256 (hex, first 16 bytes) of these routes' definitions (cached per objects)."""
    key = tuple(id(r) for r in routes)
    hit = _route_digests.get(key)
    if hit is not None:
        return hit[1]
    text = json.dumps([r.to_dict() for r in routes], sort_keys=True, default=repr)
    digest = hashlib.sha256(text.encode()).hexdigest()[:32]
    if len(_route_digests) >= 1024:
        _route_digests.clear()
    _route_digests[key] = (routes, digest)  # holding the routes keeps their ids unique
    return digest


def _lookup_tables(lookup: ProfileLookup) -> tuple[list[float], ...]:
    return (
        lookup.psi_drive_kwh_kg,
        lookup.time_s,
        lookup.aux_energy_kwh,
        lookup.aux_at_point_kwh,
    )


def _array_bytes(a: array[float]) -> bytes:
    if _BIG_ENDIAN:
        a = array(a.typecode, a)
        a.byteswap()
    return a.tobytes()


def _encode(a: array[float], encoding: str) -> bytes:
    """An array's bytes: ``raw`` (little-endian) or ``xs`` (each value's bits XORed with
    the previous value's, then the bytes grouped by significance: slowly changing series
    become long runs of equal bytes that zlib packs well; exact and reversible)."""
    raw = _array_bytes(a)
    if encoding == "raw":
        return raw
    size = _ITEM_SIZE[a.typecode]
    bits = np.frombuffer(raw, dtype=f"<u{size}")
    x = bits.copy()
    x[1:] ^= bits[:-1]
    return x.view(np.uint8).reshape(-1, size).T.tobytes()


def _decode(raw: bytes, typecode: str, encoding: str) -> array[float]:
    """Inverse of :func:`_encode`."""
    if encoding == "xs":
        size = _ITEM_SIZE[typecode]
        x = np.frombuffer(raw, dtype=np.uint8).reshape(size, -1).T.copy().view(f"<u{size}")
        raw = np.bitwise_xor.accumulate(x.ravel()).astype(f"<u{size}").tobytes()
    elif encoding != "raw":
        raise ValueError(f"unknown array encoding {encoding!r}")
    if typecode not in _ITEM_SIZE:
        raise ValueError(f"unknown array type {typecode!r}")
    a: array[float] = array(typecode)
    a.frombytes(raw)
    if _BIG_ENDIAN:
        a.byteswap()
    return a


# ---------------------------------------------------------------------- snapshot
def snapshot_engine(
    engine: VehicleEngine,
    *,
    embed_profile: bool = False,
    compress: bool = True,
    meta: dict[str, Any] | None = None,
) -> bytes:
    """The whole state of ``engine`` as bytes (format: module docstring).

    Parameters
    ----------
    engine : VehicleEngine
        The engine; it is only read.
    embed_profile : bool
        Also carry the running trip's profile tables, so that restoring needs no store
        that still holds that profile (tens to hundreds of kB more, by route length).
    compress : bool
        Compress the body with zlib.
    meta : dict or None
        The caller's own JSON-serialisable data, kept in the same bytes and returned by
        :func:`snapshot_info` (a checkpoint's stream position, so that what the snapshot
        covers and the snapshot are written in one value).

    Returns
    -------
    bytes
        The snapshot [bytes].
    """
    blobs: list[tuple[str, array[float]]] = []
    encoding = "xs" if compress else "raw"
    cleaner = engine.cleaner.get_state()
    blobs.append(("cleaner.dts", array("d", cleaner.pop("dts"))))
    detector = engine.detector.get_state()
    named: dict[str, Route] = {r.id: r for r in engine.detector.routes}
    trip_state: dict[str, Any] | None = None
    profile_tables: dict[str, Any] | None = None
    trip = engine.trip
    if trip is not None:
        named[trip.route.id] = trip.route
        trip_state = trip.get_state()
        lookup = trip.lookup
        trip_state["profile_digest"] = None if lookup is None else profile_digest(lookup)
        for name in ("rec_t", "rec_d", "rec_ed", "rec_ea"):
            blobs.append((f"trip.{name}", getattr(trip, name)))
        if embed_profile and lookup is not None:
            profile_tables = {
                "step_m": lookup.step_m,
                "aux_step_s": lookup.aux_step_s,
                "aux_power_mean_w": lookup.aux_power_mean_w,
            }
            for name, table in zip(_TABLE_NAMES, _lookup_tables(lookup), strict=True):
                blobs.append((f"profile.{name}", array("d", table)))
    header = {
        "engine": engine.get_state(),
        "settings": settings_digest(engine.settings),
        "routes": _routes_digest([named[k] for k in sorted(named)]),
        "cleaner": cleaner,
        "detector": detector,
        "trip": trip_state,
        "profile_tables": profile_tables,
        "completed": [s.to_dict() for s in engine.completed],
        "meta": {} if meta is None else dict(meta),
        "blobs": [[name, a.typecode, len(a), encoding] for name, a in blobs],
    }
    head = json.dumps(header, separators=(",", ":")).encode()
    parts = [_U32.pack(len(head)), head]
    parts.extend(_encode(a, encoding) for _, a in blobs)
    body = b"".join(parts)
    flags = 0
    if compress:
        body = zlib.compress(body, 1)
        flags |= FLAG_ZLIB
    return _PREFIX.pack(MAGIC, FORMAT_VERSION, flags, len(body), zlib.crc32(body)) + body


_TABLE_NAMES = ("psi_drive_kwh_kg", "time_s", "aux_energy_kwh", "aux_at_point_kwh")


# ---------------------------------------------------------------------- reading
def _open(data: bytes) -> tuple[dict[str, Any], dict[str, array[float]]]:
    """Check the frame and parse the body: (header, blobs by name)."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise SnapshotError(f"an engine snapshot is bytes, got {type(data).__name__}")
    data = bytes(data)
    if len(data) < _PREFIX.size or data[:4] != MAGIC:
        raise SnapshotError(
            "not an engine snapshot (no 'BESN' magic); pass the bytes snapshot_engine wrote"
        )
    _, version, flags, length, crc = _PREFIX.unpack_from(data)
    if version not in READABLE_VERSIONS:
        raise SnapshotError(
            f"engine snapshot of format version {version}; this busenergy reads version "
            f"{FORMAT_VERSION}: restore it with the busenergy that wrote it, or start the "
            "vehicle afresh and replay its unacknowledged samples"
        )
    if flags & ~FLAG_ZLIB:
        raise SnapshotError(f"engine snapshot with unknown flags {flags:#x}: corrupt or newer")
    body = data[_PREFIX.size :]
    if len(body) != length:
        raise SnapshotError(
            f"engine snapshot truncated or padded: body of {len(body)} bytes, header says "
            f"{length}; read the whole value again"
        )
    if zlib.crc32(body) != crc:
        raise SnapshotError("engine snapshot corrupt (CRC-32 mismatch); read it again")
    try:
        if flags & FLAG_ZLIB:
            body = zlib.decompress(body)
        (n_head,) = _U32.unpack_from(body)
        header = json.loads(body[4 : 4 + n_head].decode())
        if not isinstance(header, dict):
            raise ValueError("header is not a JSON object")
        pos = 4 + n_head
        blobs: dict[str, array[float]] = {}
        for name, typecode, count, encoding in header["blobs"]:
            size = _ITEM_SIZE[typecode] * int(count)
            if pos + size > len(body):
                raise ValueError(f"blob {name} runs past the end")
            blobs[str(name)] = _decode(body[pos : pos + size], typecode, str(encoding))
            pos += size
        if pos != len(body):
            raise ValueError(f"{len(body) - pos} bytes after the last blob")
        header["format_version"] = int(version)
    except (ValueError, KeyError, TypeError, OverflowError, struct.error, zlib.error) as exc:
        raise SnapshotError(f"engine snapshot malformed ({exc}); it cannot be restored") from None
    return header, blobs


def snapshot_info(data: bytes) -> SnapshotInfo:
    """What ``data`` holds (vehicle, last sample time, trip), without building an engine.

    Raises
    ------
    SnapshotError
        When the bytes are not a readable snapshot of this format version.
    """
    header, _ = _open(data)
    try:
        cleaner = header["cleaner"]
        counters = cleaner["counters"]
        samples = sum(
            int(counters[k]) for k in ("accepted", "bad_time", "duplicate", "time_backwards")
        )
        trip = header["trip"]
        return SnapshotInfo(
            format_version=int(header["format_version"]),
            vehicle_id=str(header["engine"]["vehicle_id"]),
            time_s=float(cleaner["time_s"]),
            samples=samples,
            trip_id="" if trip is None else str(trip["trip_id"]),
            completed_trips=len(header["completed"]),
            size_bytes=len(data),
            has_drivetrain=bool(header["engine"]["has_drivetrain"]),
            meta=dict(header["meta"]),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise SnapshotError(f"engine snapshot malformed ({exc}); it cannot be restored") from None


# ---------------------------------------------------------------------- restore
def restore_engine(
    data: bytes,
    routes: RouteSet,
    profiles: RouteProfiles,
    learner: Learner | None,
    settings: EngineSettings,
    has_drivetrain: bool = True,
    on_record: Callable[[TripRecord, TripSummary], None] | None = None,
    *,
    profile_source: ProfileSource | None = None,
) -> VehicleEngine:
    """A new engine that continues exactly where the snapshot's engine stood.

    Parameters
    ----------
    data : bytes
        What :func:`snapshot_engine` returned.
    routes : RouteSet
        The routes; every route the snapshot names must be there, unchanged.
    profiles : RouteProfiles
        The profile cache the new engine uses (over the store the old one used).
    learner : Learner or None
        The learner the new engine reports trips to.
    settings : EngineSettings
        Must be the settings the snapshot's engine ran with.
    has_drivetrain : bool
        Must be what the snapshot's engine had.
    on_record : callable or None
        As for :class:`VehicleEngine`.
    profile_source : callable or None
        ``(route_id, kind, digest) -> ProfileLookup or None``: where to find the running
        trip's profile when neither the cache nor the store's newest of its kind is it.

    Returns
    -------
    VehicleEngine
        The restored engine.

    Raises
    ------
    SnapshotError
        For bytes that are not a snapshot of this format version, corrupt or truncated
        ones, other settings, routes or drive-train setting, or a running trip's profile
        that cannot be found. Nothing is half restored.
    """
    header, blobs = _open(data)
    try:
        return _restore(
            header,
            blobs,
            routes,
            profiles,
            learner,
            settings,
            has_drivetrain,
            on_record,
            profile_source,
        )
    except SnapshotError:
        raise
    except (KeyError, TypeError, ValueError, AttributeError, IndexError, OverflowError) as exc:
        # UnknownRouteError is a KeyError, InputError a ValueError
        text = str(exc) if isinstance(exc, BusEnergyError) else f"{type(exc).__name__}: {exc}"
        raise SnapshotError(f"engine snapshot cannot be restored: {text}") from None


def _expect_keys(part: str, state: Any, expected: dict[str, Any]) -> dict[str, Any]:
    if not isinstance(state, dict):
        raise SnapshotError(f"engine snapshot malformed: {part} is not an object")
    missing = sorted(set(expected) - set(state))
    extra = sorted(set(state) - set(expected))
    if missing or extra:
        raise SnapshotError(
            f"engine snapshot malformed: {part} lacks {missing} / has unknown {extra}"
        )
    return state


def _restore(
    header: dict[str, Any],
    blobs: dict[str, array[float]],
    routes: RouteSet,
    profiles: RouteProfiles,
    learner: Learner | None,
    settings: EngineSettings,
    has_drivetrain: bool,
    on_record: Callable[[TripRecord, TripSummary], None] | None,
    profile_source: ProfileSource | None,
) -> VehicleEngine:
    if header["settings"] != settings_digest(settings):
        raise SnapshotError(
            "engine snapshot was taken with other engine settings; restore it with the "
            "settings its engine ran with (EngineSettings.to_dict() of the old owner)"
        )
    est = header["engine"]
    if not isinstance(est, dict):
        raise SnapshotError("engine snapshot malformed: engine is not an object")
    if bool(est["has_drivetrain"]) != has_drivetrain:
        raise SnapshotError(
            f"engine snapshot has has_drivetrain={bool(est['has_drivetrain'])}, the restore "
            f"was asked for {has_drivetrain}; pass the vehicle's own setting"
        )
    engine = VehicleEngine(
        str(est["vehicle_id"]), routes, profiles, learner, settings, has_drivetrain, on_record
    )
    fresh = engine.get_state()
    old = int(header.get("format_version", FORMAT_VERSION)) < 5
    if old:
        # (issue 12 point 2) version 4 knew no bellows: the engine's defaults; a version 4
        # header over a body with the bellow state is a corrupted version field (the CRC
        # covers the body only), never a snapshot to read with the bellows dropped
        ts_old = header.get("trip")
        if {"bellows", "bellow_window"} & est.keys() or (
            isinstance(ts_old, dict) and "bellow" in ts_old
        ):
            raise SnapshotError(
                "engine snapshot malformed: format version 4 with version 5's bellow state "
                "(a corrupted version field); it cannot be restored, read it again"
            )
        est = dict(est, bellows=fresh["bellows"], bellow_window=fresh["bellow_window"])
    _expect_keys("engine", est, fresh)
    expected = engine.cleaner.get_state()
    del expected["dts"]  # a blob of its own
    cleaner = _expect_keys("cleaner", header["cleaner"], expected)
    detector = _expect_keys("detector", header["detector"], engine.detector.get_state())
    cleaner = dict(cleaner, dts=list(blobs["cleaner.dts"]))
    candidates = [routes.get(str(i)) for i in detector["routes"]]
    route_id = str(detector["route"])
    det_route = routes.get(route_id) if route_id else None
    named = {r.id: r for r in candidates}
    if det_route is not None:
        named[det_route.id] = det_route
    trip: _Trip | None = None
    ts = header["trip"]
    if ts is not None:
        trip_route = routes.get(str(ts["route"]))
        named[trip_route.id] = trip_route
    if header["routes"] != _routes_digest([named[k] for k in sorted(named)]):
        raise SnapshotError(
            f"the routes {', '.join(sorted(named))} differ from those the snapshot's engine "
            "ran with; restore with the same routes file"
        )
    if ts is not None:
        if old:
            ts = dict(ts, bellow=None)
        trip = _restore_trip(
            ts, blobs, header["profile_tables"], trip_route, profiles, profile_source
        )
    completed = [TripSummary.from_dict(s) for s in header["completed"]]
    engine.cleaner.set_state(cleaner)
    engine.detector.set_state(detector, candidates, det_route)
    engine.set_state(est, trip, completed)
    return engine


def _restore_trip(
    ts: dict[str, Any],
    blobs: dict[str, array[float]],
    tables: dict[str, Any] | None,
    route: Route,
    profiles: RouteProfiles,
    profile_source: ProfileSource | None,
) -> _Trip:
    digest = ts["profile_digest"]
    kind = str(ts["profile_kind"])
    lookup: ProfileLookup | None = None
    if digest is not None:
        lookup = _find_profile(route.id, kind, str(digest), tables, blobs, profiles, profile_source)
    nan = float("nan")
    trip = _Trip(
        route,
        str(ts["trip_id"]),
        kind,
        lookup,
        (float(ts["t0"]), float(ts["d0"]), float(ts["eb0"]), float(ts["ed0"]), nan),
        float(ts["normative_kwh"]),
        (float(ts["mass_kg"]), float(ts["mass_p"])),
        (float(ts["gain"]), float(ts["gain_p"])),
    )
    expected = dict(trip.get_state(), profile_digest=None)
    _expect_keys("trip", ts, expected)
    trip.set_state(
        ts, blobs["trip.rec_t"], blobs["trip.rec_d"], blobs["trip.rec_ed"], blobs["trip.rec_ea"]
    )
    return trip


def _find_profile(
    route_id: str,
    kind: str,
    digest: str,
    tables: dict[str, Any] | None,
    blobs: dict[str, array[float]],
    profiles: RouteProfiles,
    profile_source: ProfileSource | None,
) -> ProfileLookup:
    """The running trip's profile: carried along, cached, in the store, or from the source."""
    if tables is not None:
        carried = ProfileLookup(
            step_m=float(tables["step_m"]),
            psi_drive_kwh_kg=list(blobs["profile.psi_drive_kwh_kg"]),
            time_s=list(blobs["profile.time_s"]),
            aux_step_s=float(tables["aux_step_s"]),
            aux_energy_kwh=list(blobs["profile.aux_energy_kwh"]),
            aux_power_mean_w=float(tables["aux_power_mean_w"]),
            aux_at_point_kwh=list(blobs["profile.aux_at_point_kwh"]),
        )
        if profile_digest(carried) != digest:
            raise SnapshotError("engine snapshot corrupt: its profile tables fail their digest")
        return carried
    candidates: list[Callable[[], ProfileLookup | None]] = []

    def cached() -> ProfileLookup | None:
        active = profiles.active(route_id)
        return active.lookup if active is not None and active.kind == kind else None

    def stored() -> ProfileLookup | None:
        store = profiles.store
        found = store.load_profile(route_id, kind) if store is not None else None
        return found.lookup() if found is not None and found.healthy else None

    candidates.extend((cached, stored))
    if profile_source is not None:
        source = profile_source
        candidates.append(lambda: source(route_id, kind, digest))
    for get in candidates:
        try:
            lookup = get()
        except BusEnergyError:  # a corrupt or unreachable profile: try the next place
            lookup = None
        if lookup is not None and profile_digest(lookup) == digest:
            return lookup
    raise SnapshotError(
        f"the {kind} profile of route {route_id!r} the running trip uses (digest "
        f"{digest[:16]}...) is neither cached nor the store's newest {kind} profile; pass a "
        "profile_source that finds it, or take snapshots with embed_profile=True"
    )


__all__ = [
    "FORMAT_VERSION",
    "MAGIC",
    "ProfileSource",
    "SnapshotInfo",
    "profile_digest",
    "restore_engine",
    "settings_digest",
    "snapshot_engine",
    "snapshot_info",
]
