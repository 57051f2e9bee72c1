"""The onboard process's parameters (component 191): what ``gcs vehicle configure`` writes.

:class:`OnboardParams` serves every component-191 name of :data:`gcs.paramdefs.PARAMS`
(docs/PARAMETERS.md): the controller gains and limits of eq. (9) (``CTL_*``), the failsafes
(``FS_*``), the carried pattern (``PAT_*``), the camera rate (``CAM_FPS``), the PX4Flow quality
threshold (``FLOW_MIN_Q``) and the follow target (``FOLL_*``, held by
:class:`gcs.onboard.targets.TargetManager`, docs/ONBOARD.md).

MAVLink (to the vehicle's system id, component 191 or 0), through
:class:`gcs.onboard.relay.GroundRelay`:

* ``PARAM_REQUEST_LIST`` → one ``PARAM_VALUE`` per parameter (index = the table's order);
  ``PARAM_REQUEST_READ`` by name or index; ``PARAM_SET`` → the ``PARAM_VALUE`` echo with the
  value now held (a refused value echoes the old one, plus a STATUSTEXT with the reason).
* The protocol is :class:`gcs.links.mav.param_server.ParamServer` (PX4's refusals: PARAM_ERROR
  for an unknown name, PARAM_ERROR plus the echo of the old value for a refused value).
* Integer parameters (``PAT_ID``, ``FLOW_MIN_Q``, MAV_PARAM_TYPE_INT32) travel in one encoding
  for every peer, as on PX4: bytewise (``onboard.param_encoding``, default ``bytewise``; ``cast``
  for a ground that only speaks C-cast), announced in ``AUTOPILOT_VERSION`` (answered to
  MAV_CMD_REQUEST_MESSAGE 148 and MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES 520) as
  MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE or _C_CAST; the codec is
  :mod:`gcs.links.mav.params`.
* ``MAV_CMD_PREFLIGHT_STORAGE`` (245): param1 = 1 writes every value to the parameter file,
  0 reloads it, 2 resets to the vehicle file's values (not written until a 1); acknowledged
  ACCEPTED (FAILED if the file cannot be written, with a STATUSTEXT).

Storage: ``<log_dir>/<vehicle name>.params`` (QGroundControl's tab-separated format,
:func:`gcs.paramdefs.format_param_file`), next to the onboard logs, written atomically
(gcs.storage.write_atomic: temporary file in the same folder, fsync, ``os.replace``); an
unreadable file found at start is kept aside as ``<file>.corrupt-<UTC time>``, reported on
stderr and in a STATUSTEXT, and only then replaced by the vehicle file's values.  At start the stored values
override the vehicle TOML (the TOML is the default, as firmware defaults are): the effective
configuration is :attr:`OnboardParams.config`.  Stored ``FOLL_*`` values are restored into
the follow parameters only when the start target is not a ``pattern:`` target (an explicit
start target wins: it is the flight's command, not a setting).

Applied to the running loop (between control steps — the relay is polled by the loop) where
that is safe: ``CTL_*`` (except ``CTL_RATE``) into the controller, ``FS_*`` into the failsafe
state machine (``FS_DET_HOLD`` also into the estimator's validity window, ``FS_GCS_LOST`` into
the relay), ``FLOW_MIN_Q`` into the estimator.  ``PAT_*``, ``CAM_FPS`` and ``CTL_RATE`` are
stored and take effect at the next start (the detector is built for one pattern size; the
loop's rate is fixed when it starts) — a STATUSTEXT says so.  Each value is checked against
its metadata range (:mod:`gcs.links.mav.metadata`) and its config field's limits (a refused
value is not stored); a combination that breaks a
cross-field rule (``thrust_min < thrust_max``, ``detection_hold_s <= detection_land_s``) is
stored but applied only once the section is consistent again, so the one-by-one writes of
``configure`` in table order always go through.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from pathlib import Path
from typing import Annotated, Any

from pydantic import TypeAdapter, ValidationError

from gcs.links.mav import metadata
from gcs.links.mav.param_server import ParamServer
from gcs.links.mav.params import ParamEncoding, encode_param
from gcs.paramdefs import (
    INT32,
    ONBOARD,
    PARAMS,
    ParamDef,
    ParamRow,
    config_to_params,
    format_param_file,
    parse_param_file,
)

log = logging.getLogger(__name__)

MAV_CMD_PREFLIGHT_STORAGE = 245
MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
AUTOPILOT_VERSION_ID = 148
CAP_PARAM_FLOAT = 2  # MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
CAP_MAVLINK2 = 8192  # MAV_PROTOCOL_CAPABILITY_MAVLINK2
CAP_BYTEWISE = 16  # MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
CAP_C_CAST = 1 << 17  # MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST

Encoding = ParamEncoding

LIVE_SECTIONS = ("controller", "failsafe", "px4flow")
RESTART_NAMES = frozenset({"CTL_RATE", "PAT_ID", "PAT_D_OUT", "PAT_D_IN", "CAM_FPS"})
"""Stored, effective at the next start (module docstring)."""

DEFS: tuple[ParamDef, ...] = tuple(p for p in PARAMS if p.component == ONBOARD)
NAMES: tuple[str, ...] = tuple(p.name for p in DEFS)
BY_NAME: dict[str, ParamDef] = {p.name: p for p in DEFS}


def param_file(log_dir: Path, name: str) -> Path:
    """Where a vehicle's onboard parameters are stored: ``<log_dir>/<name>.params``."""
    return Path(log_dir) / f"{name}.params"


# ------------------------------------------------------------------------------ encodings


def encode_int(value: int, encoding: Encoding) -> float:
    """The PARAM_VALUE float of an INT32 ``value`` (:func:`gcs.links.mav.params.encode_param`)."""
    return encode_param(int(value), INT32, encoding)


# ------------------------------------------------------------------------------ config fields


def _section_field(d: ParamDef) -> tuple[str, str]:
    sec, _, fld = d.field.partition(".")
    return sec, fld


def _to_field(d: ParamDef, value: int | float) -> Any:
    """Parameter value → config field value (the documented sentinels back to None)."""
    if d.name == "PAT_ID" and int(value) == -1:
        return None
    if d.name == "PAT_D_IN" and float(value) == 0.0:
        return None
    return int(value) if d.type == INT32 else float(value)


class OnboardParams:
    """The component-191 parameter store of one onboard process (module docstring).

    ``cfg``: the vehicle config (its values are the defaults); ``targets``: the process's
    TargetManager (FOLL_*); ``path``: the parameter file (None = not persisted, a
    PREFLIGHT_STORAGE write then fails); ``encoding``: the integer encoding announced.
    """

    def __init__(
        self,
        cfg: Any,
        targets: Any,
        path: Path | None,
        *,
        encoding: Encoding | None = None,
    ) -> None:
        self.base_cfg = cfg
        self.targets = targets
        self.path = Path(path) if path is not None else None
        onboard = getattr(cfg, "onboard", None)
        self.encoding: Encoding = encoding or getattr(onboard, "param_encoding", "bytewise")
        self.defaults: dict[str, int | float] = {
            n: v for n, (_, v) in config_to_params(cfg, None).items() if n in BY_NAME and ":" not in
            BY_NAME[n].field
        }  # fmt: skip
        self.values: dict[str, int | float] = dict(self.defaults)
        self.loop: Any = None
        self.relay: Any = None
        self.restored: list[str] = []
        """Names whose stored value differed from the vehicle file at start."""
        self.corrupt: str | None = None
        """Why the stored file was unusable at start and where it was kept (None = fine)."""

    # ---- construction ----------------------------------------------------------------------

    @classmethod
    def open(cls, cfg: Any, targets: Any, log_dir: Path, **kw: Any) -> OnboardParams:
        """The store for ``cfg`` with its stored values (``<log_dir>/<name>.params``) loaded.

        Temporary files of interrupted writes are removed first.  A missing file is normal
        (nothing stored yet).  A file that cannot be read or parsed is never silently
        replaced: it is renamed to ``<file>.corrupt-<UTC time>`` (gcs.storage.quarantine),
        reported on stderr and kept in :attr:`corrupt` (the process sends it as STATUSTEXT),
        and only then are the vehicle file's values used — a vehicle must still start.
        """
        from gcs.errors import DataError
        from gcs.storage import clean_temps, quarantine

        store = cls(cfg, targets, param_file(log_dir, cfg.name), **kw)
        if store.path is None:
            return store
        for p in clean_temps(store.path):
            log.info("%s: removed the temporary file of an interrupted write", p)
        if store.path.exists():
            try:
                store.restored = store.load()
            except DataError as e:
                store.values = dict(store.defaults)
                kept = "left in place (not a regular file)"
                if store.path.is_file():
                    try:
                        kept = f"kept as {quarantine(store.path).name}"
                    except OSError as qe:
                        kept = f"cannot be moved aside ({qe.strerror})"
                store.corrupt = f"{e}; {kept}"
                log.error("parameter store corrupt: %s; using the vehicle file's values",
                          store.corrupt)  # fmt: skip
            if store.restored:
                log.info("%s: stored values used for %s", store.path, ", ".join(store.restored))
        return store

    @property
    def config(self) -> Any:
        """The vehicle config with the held values (sections that fail a cross-field rule
        keep the vehicle file's values)."""
        cfg = self.base_cfg
        for sec in ("controller", "failsafe", "px4flow", "pattern", "camera"):
            new = self._section(sec)
            if new is not None:
                cfg = cfg.model_copy(update={sec: new})
        return cfg

    def _section(self, sec: str) -> Any:
        """The config section ``sec`` with the held values, or None if they are inconsistent."""
        old = getattr(self.base_cfg, sec)
        upd = {}
        for d in DEFS:
            s, fld = _section_field(d)
            if s == sec and ":" not in d.field and d.name in self.values:
                upd[fld] = _to_field(d, self.values[d.name])
        if not upd:
            return old
        try:
            return type(old).model_validate({**old.model_dump(), **upd})
        except ValidationError:
            return None

    # ---- values ----------------------------------------------------------------------------

    def names(self) -> list[str]:
        return [n for n in NAMES if n in self.values or ":" in BY_NAME[n].field]

    def get(self, name: str) -> int | float:
        d = BY_NAME[name]
        if ":" in d.field:
            return float(self.targets.params[name])
        return self.values[name]

    def check(self, name: str, value: float) -> tuple[int | float, str | None]:
        """(value as held, None) if ``value`` is acceptable for ``name``, else (_, reason)."""
        d = BY_NAME.get(name)
        if d is None or (":" not in d.field and name not in self.values):
            return value, f"no parameter {name}"
        if not math.isfinite(value):
            return value, f"{name}: value must be finite"
        outside = metadata.check(name, value, ONBOARD)  # the range shown by gcs params show
        if outside is not None:
            return value, outside
        if d.type == INT32:
            if not float(value).is_integer():
                return value, f"{name}: integer parameter"
            value = int(value)
        else:
            value = _f32(value)
        if ":" in d.field:
            return value, None  # FOLL_*: TargetManager.set_param decides
        sec, fld = _section_field(d)
        model = type(getattr(self.base_cfg, sec))
        fi = model.model_fields[fld]
        try:
            TypeAdapter(Annotated[fi.annotation, *fi.metadata]).validate_python(_to_field(d, value))
        except ValidationError as e:
            why = e.errors()[0].get("msg", "invalid")
            return value, f"{name}={value}: {why} ({d.field})"
        return value, None

    def set(self, name: str, value: float, *, apply: bool = True) -> str | None:
        """Hold ``value`` for ``name`` (and apply it to the running loop); the refusal reason
        or None."""
        held, why = self.check(name, value)
        if why is not None:
            return why
        d = BY_NAME[name]
        if ":" in d.field:
            return None if self.targets.set_param(name, float(held)) else f"{name}={held}: refused"
        self.values[name] = held
        if apply:
            self._apply(d)
        return None

    def _apply(self, d: ParamDef) -> None:
        sec, _ = _section_field(d)
        loop = self.loop
        if loop is None or sec not in LIVE_SECTIONS or d.name in RESTART_NAMES:
            return
        new = self._section(sec)
        if new is None:
            log.info("%s stored; %s applies when the section is consistent again", d.name, sec)
            return
        loop.cfg = loop.cfg.model_copy(update={sec: new})
        if sec == "controller":
            loop.ctl.cfg = new
            loop.ctl.max_tilt = math.radians(new.max_tilt_deg)
        elif sec == "failsafe":
            loop.fs.cfg = new
            est = loop.est
            est.p = dataclasses.replace(est.p, detection_hold_s=new.detection_hold_s)
            if self.relay is not None:
                self.relay.lost_after_s = new.ground_link_lost_s
        elif sec == "px4flow":
            est = loop.est
            est.p = dataclasses.replace(est.p, min_quality=new.min_quality)

    def attach(self, loop: Any, relay: Any = None) -> None:
        """Apply changes to this running loop from now on (and its relay's link timeout)."""
        self.loop = loop
        self.relay = relay if relay is not None else getattr(loop, "relay", None)

    # ---- storage ---------------------------------------------------------------------------

    def rows(self, sysid: int | None = None) -> list[ParamRow]:
        sysid = sysid if sysid is not None else int(getattr(self.base_cfg, "sysid", 1))
        return [ParamRow(sysid, ONBOARD, n, self.get(n), BY_NAME[n].type) for n in self.names()]

    def save(self) -> Path:
        """Write every value to the parameter file atomically; OSError if it cannot."""
        if self.path is None:
            raise OSError("no parameter file configured")
        from gcs.storage import write_atomic

        text = format_param_file(self.rows(), f"gcs onboard parameters of {self.base_cfg.name}")
        return write_atomic(self.path, text)

    def load(self) -> list[str]:
        """Read the parameter file into the held values (applied to a running loop); the
        names whose value differs from the vehicle file.  DataError for a malformed file;
        unknown names and refused values are logged and skipped."""
        from gcs.onboard.targets import PatternHold

        assert self.path is not None
        from gcs.inputs import read_text

        rows = parse_param_file(read_text(self.path, "params"), str(self.path))
        keep_follow = isinstance(getattr(self.targets, "target", None), PatternHold)
        changed = []
        for r in rows:
            if r.component not in (None, ONBOARD) or r.name not in BY_NAME:
                log.warning("%s:%d: %s is not an onboard parameter: skipped", self.path, r.line,
                            r.name)  # fmt: skip
                continue
            if ":" in BY_NAME[r.name].field and keep_follow:
                continue
            why = self.set(r.name, float(r.value))
            if why is not None:
                log.warning("%s:%d: %s: skipped", self.path, r.line, why)
            elif r.name in self.defaults and self.values[r.name] != self.defaults[r.name]:
                changed.append(r.name)
        return changed

    def reset(self) -> None:
        """Back to the vehicle file's values (applied; not stored until a save)."""
        self.values = dict(self.defaults)
        for sec in LIVE_SECTIONS:
            d = next((d for d in DEFS if _section_field(d)[0] == sec), None)
            if d is not None:
                self._apply(d)

    # ---- MAVLink ---------------------------------------------------------------------------

    def type_of(self, name: str) -> int:
        return BY_NAME[name].type

    def server(self, relay: Any) -> ParamServer:
        """The parameter protocol for this store over ``relay`` (built once per relay)."""
        srv = getattr(self, "_server", None)
        if srv is None or srv[0] is not relay:
            p = ParamServer(
                self, int(getattr(relay, "sysid", getattr(self.base_cfg, "sysid", 1))), ONBOARD,
                lambda msg, _req: relay.send(msg), encoding=self.encoding,
                on_refused=lambda why: relay.statustext(f"PARAM_SET {why}"[:50]),
            )  # fmt: skip
            srv = self._server = (relay, p)
        return srv[1]

    def param_value(self, relay: Any, name: str) -> None:
        relay.send(self.server(relay).value_message(name))

    def autopilot_version(self, relay: Any) -> None:
        enc = CAP_BYTEWISE if self.encoding == "bytewise" else CAP_C_CAST
        relay.send(
            relay.m.MAVLink_autopilot_version_message(
                CAP_PARAM_FLOAT | CAP_MAVLINK2 | enc, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                0, 0, int(getattr(self.base_cfg, "sysid", 0)),
            )
        )  # fmt: skip

    def handle(self, msg: Any, relay: Any) -> bool:
        """Answer one message addressed to the onboard component; False if not ours."""
        m = relay.m
        kind = msg.get_type()
        if kind == "PARAM_SET":
            before = self.server(relay).refused
            done = self.server(relay).handle(msg)
            name = _pid(msg.param_id)
            if done and self.server(relay).refused == before and name in RESTART_NAMES:
                relay.statustext(f"{name} stored: applies at next start", 6)
            return done
        if kind in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ"):
            return self.server(relay).handle(msg)
        if kind == "COMMAND_LONG":
            cmd = msg.command
            if cmd == MAV_CMD_PREFLIGHT_STORAGE:
                res = self._storage(round(msg.param1), relay)
            elif (cmd == MAV_CMD_REQUEST_MESSAGE and int(msg.param1) == AUTOPILOT_VERSION_ID) or (
                cmd == MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
            ):
                relay.send(m.MAVLink_command_ack_message(cmd, m.MAV_RESULT_ACCEPTED))
                self.autopilot_version(relay)
                return True
            else:
                return False
            relay.send(m.MAVLink_command_ack_message(cmd, res))
            return True
        return False

    def _storage(self, action: int, relay: Any) -> int:
        m = relay.m
        try:
            if action == 1:
                path = self.save()
                log.info("parameters written to %s", path)
            elif action == 0:
                if self.path is None or not self.path.exists():
                    relay.statustext("PREFLIGHT_STORAGE read: nothing stored")
                    return m.MAV_RESULT_FAILED
                self.load()
            elif action == 2:
                self.reset()
            else:
                return m.MAV_RESULT_UNSUPPORTED
        except Exception as e:  # OSError, DataError: reported, never fatal for the vehicle
            log.warning("PREFLIGHT_STORAGE %d: %s", action, e)
            relay.statustext(f"param storage failed: {e}"[:50])
            return m.MAV_RESULT_FAILED
        return m.MAV_RESULT_ACCEPTED


def _f32(value: float) -> float:
    """The shortest decimal that is the same float32 (PARAM_VALUE carries float32: 0.42 arrives
    as 0.41999998688…; held, persisted and compared as 0.42)."""
    import numpy as np

    return float(str(np.float32(value)))


def _pid(raw: Any) -> str:
    name = raw if isinstance(raw, str) else raw.decode("ascii", "replace")
    return name.rstrip("\x00")


__all__ = ["DEFS", "NAMES", "OnboardParams", "encode_int", "param_file"]
