"""ArduCopter SITL as a UAV's autopilot: the physics side of SITL's JSON interface, in lockstep.

SITL (``arducopter --model JSON:127.0.0.1``) sends one binary servo packet per
frame to UDP ``9002 + 10 * instance`` and waits for one JSON reply; its clock
advances only by the timestamps of the replies (ArduPilot's
``libraries/SITL/examples/JSON/readme.md``, ``SIM_JSON.cpp``). A frame is
``1 / SIM_RATE_HZ`` of simulated time (1200 Hz for copter), so one sync period of
the world is ``SIM_RATE_HZ * period`` frames: :meth:`ArduPilotSitl.step_tick`
runs them all against the world's state at the start of the tick and returns the
mean of the motor outputs they asked for, which the world then applies for the
tick like any autopilot's command. Nothing here reads the wall clock except the
timeout that names a SITL that stopped answering.

Frames (the world's, see :mod:`shared.messages`): world ENU and body FLU in,
SITL's NED (relative to the UAV's home) and body FRD out. The world's quadrotor
is ArduCopter's quad X in ArduCopter's motor order (servo 1 front-right, 2
back-left, 3 front-left, 4 back-right), with thrust linear in the command: PWM
1000..2000 us is command 0..1, and the parameters below set MOT_THST_EXPO 0 to
match.

The pure functions (:func:`parse_servo_packet`, :func:`motors_from_pwm`,
:func:`fdm_json`) carry the protocol; :class:`ArduPilotSitl` owns the process and
its socket.
"""

from __future__ import annotations

import logging
import math
import os
import select
import socket
import struct
import subprocess
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger("mtst.uav_agent.ardupilot")

SERVO_MAGIC_16 = 18458  # 16 channels
SERVO_MAGIC_32 = 29569  # 32 channels (SERVO_32_ENABLE)
_SERVO_HEADER = struct.Struct("<HHI")
JSON_BASE_PORT = 9002  # UDP, plus 10 per instance
MAVLINK_BASE_PORT = 5760  # TCP SERIAL0, plus 10 per instance
MAX_INSTANCE = 255  # SITL -I is a uint8: larger values wrap
PWM_MIN_US, PWM_MAX_US = 1000, 2000
REPLY_TIMEOUT_S = 30.0  # wall clock: only to name a SITL that stopped (or never started) sending frames

REPO_ROOT = Path(__file__).resolve().parents[2]
# The prebuilt binary next to the checkout (see its README); ARDUPILOT_SITL or uavs.ardupilot_binary override it.
DEFAULT_BINARY = REPO_ROOT.parent / "shared" / "ardupilot" / "arducopter"

# What the world's airframe needs on top of ArduPilot's copter.parm + copter-X.parm.
JSON_PARAMS = {
    "MOT_THST_EXPO": 0.0,  # the world's rotor thrust is linear in the command
    "MOT_THST_HOVER": 0.52,  # 1.5 kg on 4 x 7.07 N; MOT_HOVER_LEARN refines it in flight
    "MOT_PWM_MIN": 1000.0,
    "MOT_PWM_MAX": 2000.0,
    "SIM_RATE_HZ": 1200.0,
}


class ArduPilotError(RuntimeError):
    """The SITL binary is missing, would not start, died, or broke the JSON protocol."""


@dataclass(frozen=True)
class ServoFrame:
    frame_rate_hz: int
    frame_count: int
    pwm_us: tuple[int, ...]


def parse_servo_packet(data: bytes) -> ServoFrame:
    """One SITL servo packet: uint16 magic, uint16 frame_rate, uint32 frame_count, uint16 pwm[16 or 32],
    little-endian. Raises ValueError naming what is wrong."""
    if len(data) < _SERVO_HEADER.size:
        raise ValueError(f"servo packet of {len(data)} bytes, shorter than its {_SERVO_HEADER.size}-byte header")
    magic, rate, count = _SERVO_HEADER.unpack_from(data)
    channels = {SERVO_MAGIC_16: 16, SERVO_MAGIC_32: 32}.get(magic)
    if channels is None:
        raise ValueError(f"servo packet magic {magic}, expected {SERVO_MAGIC_16} or {SERVO_MAGIC_32}")
    want = _SERVO_HEADER.size + 2 * channels
    if len(data) != want:
        raise ValueError(f"servo packet of {len(data)} bytes, expected {want} for {channels} channels")
    if rate <= 0:
        raise ValueError(f"servo packet frame_rate {rate} Hz")
    pwm = struct.unpack_from(f"<{channels}H", data, _SERVO_HEADER.size)
    return ServoFrame(rate, count, pwm)


def servo_packet(frame_rate_hz: int, frame_count: int, pwm_us) -> bytes:
    """The packet SITL sends (16 channels); the inverse of :func:`parse_servo_packet`, for stand-ins."""
    pwm = list(pwm_us) + [0] * (16 - len(pwm_us))
    return _SERVO_HEADER.pack(SERVO_MAGIC_16, frame_rate_hz, frame_count) + struct.pack("<16H", *pwm[:16])


def motors_from_pwm(pwm_us) -> tuple[float, float, float, float]:
    """Servos 1-4 (ArduCopter quad X: FR, BL, FL, BR) as the world's motor commands 0..1, same order.
    A channel SITL leaves at 0 (not yet output) is 0."""
    out = []
    for v in pwm_us[:4]:
        c = (float(v) - PWM_MIN_US) / (PWM_MAX_US - PWM_MIN_US)
        out.append(0.0 if c < 0.0 else (1.0 if c > 1.0 else c))
    return out[0], out[1], out[2], out[3]


def _v3(v) -> str:
    return f"[{v[0]:.9g}, {v[1]:.9g}, {v[2]:.9g}]"  # SIM_JSON reads vectors with "[%f, %f, %f]"


def fdm_json(timestamp_s: float, position_enu, velocity_enu, quaternion_wxyz, gyro_flu, specific_force_flu,
             home_enu) -> bytes:
    """SITL's physics reply for one frame, newline-terminated.

    ``timestamp`` [s] is absolute physics time; ``position`` [m] is NED from the UAV's home (the SITL's
    --home), ``velocity`` NED [m/s]; ``imu.gyro`` [rad/s] and ``imu.accel_body`` [m/s^2, specific force]
    are body FRD; ``attitude`` is roll, pitch, yaw [rad] of body FRD in NED (ZYX Euler).
    Inputs are the world's: ENU, body FLU, quaternion world_from_body.
    """
    w, x, y, z = (float(c) for c in quaternion_wxyz)
    # R_enu_flu from the quaternion, then R_ned_frd = P R_enu_flu D with P swapping x/y and negating z,
    # D = diag(1, -1, -1). Only the entries ZYX Euler needs.
    r00 = 1 - 2 * (y * y + z * z)
    r01 = 2 * (x * y - w * z)
    r02 = 2 * (x * z + w * y)
    r10 = 2 * (x * y + w * z)
    r11 = 1 - 2 * (x * x + z * z)
    r12 = 2 * (y * z - w * x)
    r20 = 2 * (x * z - w * y)
    r21 = 2 * (y * z + w * x)
    r22 = 1 - 2 * (x * x + y * y)
    # rows of R_ned_frd: [r10, -r11, -r12], [r00, -r01, -r02], [-r20, r21, r22]
    n00, n10, n20, n21, n22 = r10, r00, -r20, r21, r22
    roll = math.atan2(n21, n22)
    pitch = -math.asin(max(-1.0, min(1.0, n20)))
    yaw = math.atan2(n10, n00)
    pos = (position_enu[1] - home_enu[1], position_enu[0] - home_enu[0], -(position_enu[2] - home_enu[2]))
    vel = (velocity_enu[1], velocity_enu[0], -velocity_enu[2])
    gyro = (gyro_flu[0], -gyro_flu[1], -gyro_flu[2])
    acc = (specific_force_flu[0], -specific_force_flu[1], -specific_force_flu[2])
    # No space after a colon: SIM_JSON steps over '":' and sscanf()s the value right there.
    return (f'{{"timestamp":{timestamp_s:.9f},"imu":{{"gyro":{_v3(gyro)},"accel_body":{_v3(acc)}}},'
            f'"position":{_v3(pos)},"attitude":{_v3((roll, pitch, yaw))},'
            f'"velocity":{_v3(vel)}}}\n').encode()


def _die_with_parent() -> None:
    """In the SITL child before exec: SIGKILL when the process that started it dies (Linux
    PR_SET_PDEATHSIG), so a killed agent leaves no SITL holding its ports."""
    try:
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        pass


def resolve_binary(configured: str | None, env_value: str | None) -> Path:
    """The SITL binary to run: ``uavs.ardupilot_binary``, else ``ARDUPILOT_SITL``, else the prebuilt one
    in ``../shared/ardupilot``. Raises ArduPilotError naming the path when it is not an executable file."""
    path = Path(configured or env_value or DEFAULT_BINARY).expanduser()
    if not path.is_file() or not os.access(path, os.X_OK):
        source = ("uavs.ardupilot_binary" if configured else "ARDUPILOT_SITL" if env_value
                  else "the default (../shared/ardupilot/arducopter)")
        raise ArduPilotError(f"ArduCopter SITL binary {path} (from {source}) is not an executable file")
    return path


class ArduPilotSitl:
    """One ``arducopter --model JSON`` process and its JSON physics socket.

    ``instance`` shifts SITL's ports by 10 (MAVLink on TCP ``5760 + 10 * instance``, JSON on UDP
    ``9002 + 10 * instance``); ``home`` is (lat deg, lon deg, alt m AMSL, yaw deg) and ``home_enu`` the
    same point in the world frame [m]; ``start_epoch_s`` is SITL's calendar time at simulated time 0.
    SITL's working files (eeprom.bin, logs/) go to ``workdir``, its output to ``workdir/arducopter.log``.
    """

    def __init__(self, binary: Path, workdir: Path, instance: int, home: tuple[float, float, float, float],
                 home_enu, sysid: int, start_epoch_s: int = 0, params: dict[str, float] | None = None):
        self.binary = Path(binary)
        self.workdir = Path(workdir)
        self.instance = int(instance)
        if not 0 <= self.instance <= MAX_INSTANCE:
            # SITL keeps -I in one byte: -I 257 runs as instance 1, on other ports than ours.
            raise ArduPilotError(f"SITL instance {self.instance} is outside 0-{MAX_INSTANCE} (SITL's -I is one "
                                 "byte; ARDUPILOT_INSTANCE_BASE plus the UAV id must stay within it)")
        self.home = home
        self.home_enu = tuple(float(v) for v in home_enu)
        self.sysid = int(sysid)
        self.start_epoch_s = int(start_epoch_s)
        self.params = {**JSON_PARAMS, **(params or {})}
        self.rate_hz = int(self.params["SIM_RATE_HZ"])
        self.json_port = JSON_BASE_PORT + 10 * self.instance
        self.mavlink_port = MAVLINK_BASE_PORT + 10 * self.instance
        self.serial_ports = tuple(self.mavlink_port + k for k in (0, 2, 3))  # TCP SERIAL0, SERIAL1, SERIAL2
        self.scripts: dict[str, str] = {}  # Lua scripts for SITL's scripts/ folder (name: source)
        self.proc: subprocess.Popen | None = None
        self.sock: socket.socket | None = None
        self._peer: tuple[str, int] | None = None
        self._queued: list[ServoFrame] = []  # received while dropping resends, not yet handed out
        self._pending: ServoFrame | None = None  # the tick's first packet, received, not yet answered
        self.frames = 0
        self.resends = 0  # packets SITL sent again (a reply later than SITL's 1 s of wall time)

    def bind(self) -> None:
        """Open the JSON physics socket (UDP 127.0.0.1:json_port), where SITL sends its servo packets."""
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(("127.0.0.1", self.json_port))
        except OSError as exc:
            self.sock.close()
            self.sock = None
            raise ArduPilotError(f"JSON physics port UDP 127.0.0.1:{self.json_port} (instance {self.instance}) "
                                 f"is taken: {exc}") from exc

    def start(self) -> "ArduPilotSitl":
        """Bind the JSON socket and start SITL (from a wiped eeprom, with the defaults files)."""
        self.workdir.mkdir(parents=True, exist_ok=True)
        parm = self.workdir / "mtst.parm"
        parm.write_text("".join(f"{k} {v:g}\n" for k, v in sorted(self.params.items())))
        defaults = [self.binary.parent / "copter.parm", self.binary.parent / "copter-X.parm", parm]
        defaults = [str(p) for p in defaults if p.is_file()]
        if self.scripts:
            (self.workdir / "scripts").mkdir(exist_ok=True)
            for name, text in self.scripts.items():
                (self.workdir / "scripts" / name).write_text(text)
        for port in self.serial_ports:
            with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
                probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                try:
                    probe.bind(("0.0.0.0", port))
                except OSError as exc:
                    raise ArduPilotError(
                        f"SITL's MAVLink port TCP {port} (instance {self.instance}) is taken ({exc.strerror}): another "
                        "SITL with this -I still running? (ARDUPILOT_INSTANCE_BASE shifts the instances)") from None
        self.bind()
        lat, lon, alt, yaw = self.home
        cmd = [str(self.binary), "--model", "JSON:127.0.0.1", "--speedup", "1000", "-w",
               "-I", str(self.instance), "--home", f"{lat:.8f},{lon:.8f},{alt:.3f},{yaw:.1f}",
               "--sysid", str(self.sysid), "--start-time", str(self.start_epoch_s),
               "--serial0", "tcp:0", "--serial1", "tcp:2", "--serial2", "tcp:3", "--defaults", ",".join(defaults)]
        logf = open(self.workdir / "arducopter.log", "wb")
        try:
            self.proc = subprocess.Popen(cmd, cwd=self.workdir, stdout=logf, stderr=subprocess.STDOUT,
                                         stdin=subprocess.DEVNULL, preexec_fn=_die_with_parent)
        except OSError as exc:
            self.close()
            raise ArduPilotError(f"could not start {self.binary}: {exc}") from exc
        finally:
            logf.close()
        log.info("ArduCopter SITL instance %d (pid %d): MAVLink tcp:127.0.0.1:%d, JSON udp:%d",
                 self.instance, self.proc.pid, self.mavlink_port, self.json_port)
        return self

    def cpu_s(self) -> float | None:
        """CPU time [s] the SITL process has used so far (Linux /proc), None when not running."""
        if self.proc is None or self.proc.poll() is not None:
            return None
        try:
            fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            return None
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime

    def close(self) -> None:
        cpu = self.cpu_s()
        if cpu is not None and self.frames:
            log.info("ArduCopter SITL instance %d: %d frames, SITL CPU %.1f us per frame (%.0f us per 20 ms tick)",
                     self.instance, self.frames, cpu * 1e6 / self.frames, cpu * 1e6 / self.frames * self.rate_hz / 50)
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.proc = None
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    def __enter__(self) -> "ArduPilotSitl":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def _recv_frame(self, wait: bool = True) -> ServoFrame | None:
        """The next servo packet (None if ``wait`` is False and none is queued)."""
        if self._queued:
            return self._queued.pop(0)
        while True:
            ready, _, _ = select.select([self.sock], [], [], REPLY_TIMEOUT_S if wait else 0.0)
            if not ready:
                if not wait:
                    return None
                rc = None if self.proc is None else self.proc.poll()
                state = f"exited with status {rc}" if rc is not None else "running but silent"
                raise ArduPilotError(f"ArduCopter SITL instance {self.instance} sent no servo packet for "
                                     f"{REPLY_TIMEOUT_S:g} s ({state}; see {self.workdir / 'arducopter.log'})")
            data, addr = self.sock.recvfrom(256)
            try:
                frame = parse_servo_packet(data)
            except ValueError as exc:
                raise ArduPilotError(f"ArduCopter SITL instance {self.instance}: {exc}") from exc
            # frame_rate is the rate SITL achieves (it varies); the backend's frame length is SIM_RATE_HZ's.
            self._peer = addr
            return frame

    def _drop_resends(self, frame: ServoFrame) -> None:
        """Before answering ``frame``: drop the copies of it SITL sent meanwhile.

        SITL sends a packet again when it has waited 1 s of wall time for the reply (the world is
        slow between two ticks, or starting). Answered too, a copy would take the place of the next
        frame's reply, and the ticks would lose their alignment with SITL's frames. (A packet with
        the same frame_count *after* the reply is answered: SITL did not take the reply, as with
        the very first one, which its parser only uses as the start of its buffer.)"""
        while True:
            f = self._recv_frame(wait=False)
            if f is None:
                return
            if f.frame_count == frame.frame_count:
                self.resends += 1
            else:
                self._queued.append(f)
                return

    def begin_tick(self) -> ServoFrame:
        """Receive the first servo packet of the next tick and hold it unanswered (idempotent until
        :meth:`finish_tick`). SITL then waits: everything it wrote to its serial ports before that packet
        is in their sockets, and what is written to them now is there before it runs on."""
        if self._pending is None:
            self._pending = self._recv_frame()
            if self.frames == 0 and self.proc is not None and self.proc.poll() is not None:
                raise ArduPilotError(f"ArduCopter SITL instance {self.instance} exited with status "
                                     f"{self.proc.returncode} (see {self.workdir / 'arducopter.log'})")
        return self._pending

    def _reply(self, t_ns: int, p, vel, state) -> None:
        self.sock.sendto(fdm_json(t_ns / 1e9, p, vel, state.quaternion_wxyz, state.angular_velocity_rad_s,
                                  state.specific_force_m_s2, self.home_enu), self._peer)
        self.frames += 1

    def frames_per_tick(self, period_ns: int) -> int:
        k, rem = divmod(period_ns * self.rate_hz, 1_000_000_000)
        if rem or k < 1:
            raise ArduPilotError(f"a sync period of {period_ns} ns is not a whole number of SITL frames at "
                                 f"{self.rate_hz} Hz")
        return k

    def finish_tick(self, state, t0_ns: int, period_ns: int) -> tuple[float, float, float, float]:
        """Answer the held first packet and run the rest of the tick's frames (see :meth:`step_tick`)."""
        k = self.frames_per_tick(period_ns)
        pos, vel = state.position_m, state.velocity_m_s
        acc = [0.0, 0.0, 0.0, 0.0]
        for j in range(k):
            frame = self.begin_tick() if j == 0 else self._recv_frame()
            self._pending = None
            self._drop_resends(frame)
            mo = motors_from_pwm(frame.pwm_us)
            for i in range(4):
                acc[i] += mo[i]
            dt = j / self.rate_hz
            p = (pos[0] + vel[0] * dt, pos[1] + vel[1] * dt, pos[2] + vel[2] * dt)
            self._reply(t0_ns + j * 1_000_000_000 // self.rate_hz, p, vel, state)
        return acc[0] / k, acc[1] / k, acc[2] / k, acc[3] / k

    def step_tick(self, state, t0_ns: int, period_ns: int) -> tuple[float, float, float, float]:
        """Run SITL for one sync period from the world's ``state`` at ``t0_ns`` (a
        :class:`shared.messages.UavState`, or anything with its position, velocity, quaternion, angular
        velocity and specific force); returns the mean motor command (0..1, quad-X order).

        Frame j of the tick is answered with the state at ``t0 + j / SIM_RATE_HZ``: the position
        advanced by the velocity, everything else as at the tick's start (the world integrates the
        tick). Deterministic: the same states give SITL the same replies at the same SITL times.
        """
        self.frames_per_tick(period_ns)
        self.begin_tick()
        return self.finish_tick(state, t0_ns, period_ns)
