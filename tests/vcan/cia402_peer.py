#!/usr/bin/env python3
"""CiA 402 track drives on python-canopen: a third-party peer for `dslv drive`.

An independent implementation of the drive side, written from CiA 301 and CiA 402 (not
from dslv-can's emulator), on python-canopen's object dictionary, SDO server, NMT slave
and EMCY producer. What python-canopen's LocalNode leaves to the application is done
here: the CiA 402 state machine, PDO mapping as configured over SDO (0x1400/0x1600,
0x1800/0x1A00), synchronous TPDOs within the synchronous window 0x1007, the heartbeat
producer (0x1017) and consumer (0x1016) with the abort connection option 0x6007, the RPDO
event timer, the quick stop option code 0x605A with the deceleration 0x6085, and a motor.

Each drive's motor is a first-order model (J dw/dt = T - b w at the motor shaft); no
vehicle. Velocities are reported in 0.1 rpm (0x60A9 = 0xFFB44700), unlike dslv's own
emulated drives, so the master's unit handling is exercised too.

Usage: cia402_peer.py --channel vcan0 [--nodes 1,2] [--fault KIND:NODE@SECONDS ...]
Faults (seconds after the drive first reaches "operation enabled"):
  heartbeat-stop   the drive stops sending its heartbeat (it keeps running)
  drive-fault      over-current fault: Fault state and EMCY 0x2310
Prints "peer: ready" when both drives have sent their boot-up, and a summary line per
drive at the end (SIGTERM or SIGINT ends it).
"""

import argparse
import math
import signal
import struct
import sys
import threading
import time

import canopen
from canopen import objectdictionary as od
from canopen.sdo import SdoAbortedError

# Objects (CiA 301 / CiA 402).
DEVICE_TYPE = 0x00020192  # profile 402, servo drive
RATED_TORQUE_MNM = 1200
SI_UNIT_VELOCITY = 0xFFB44700  # 0.1 rpm: prefix 10^-1, revolutions per minute
UNITS_PER_RPM = 10.0
ENCODER_PER_REV = 4096
# Motor: rotor plus reflected belt inertia, viscous friction (time constant 14 ms).
MOTOR_J = 1.4e-4  # kg m^2
MOTOR_B = 0.01  # N m / (rad/s)

EMCY_OVERCURRENT = 0x2310
EMCY_HEARTBEAT = 0x8130
EMCY_RPDO_TIMEOUT = 0x8250

# Statusword values per state (bit 4 voltage enabled and bit 9 remote where usual).
SW = {
    "not ready": 0x0000,
    "switch on disabled": 0x0240,
    "ready": 0x0221,
    "switched on": 0x0233,
    "enabled": 0x0237,
    "quick stop": 0x0217,
    "fault reaction": 0x021F,
    "fault": 0x0208,
}


def var(name, index, sub, dtype, access="rw", default=0):
    v = od.ODVariable(name, index, sub)
    v.data_type = dtype
    v.access_type = access
    v.default = default
    return v


def record(name, index, subs, count_writable=False):
    r = od.ODRecord(name, index)
    for sub, (sname, dtype, default) in subs.items():
        access = "rw" if sub or count_writable else "ro"
        r.add_member(var(sname, index, sub, dtype, access, default))
    return r


def dictionary(node):
    d = od.ObjectDictionary()
    U8, U16, U32, I8, I16, I32 = od.UNSIGNED8, od.UNSIGNED16, od.UNSIGNED32, od.INTEGER8, od.INTEGER16, od.INTEGER32
    for v in [
        var("device type", 0x1000, 0, U32, "ro", DEVICE_TYPE),
        var("error register", 0x1001, 0, U8, "ro"),
        var("sync window", 0x1007, 0, U32),
        var("device name", 0x1008, 0, od.VISIBLE_STRING, "const", "python-canopen peer"),
        var("producer heartbeat", 0x1017, 0, U16),
        var("error code", 0x603F, 0, U16, "ro"),
        var("controlword", 0x6040, 0, U16),
        var("statusword", 0x6041, 0, U16, "ro"),
        var("abort connection option", 0x6007, 0, I16, "rw", 1),
        var("quick stop option", 0x605A, 0, I16, "rw", 2),
        var("modes of operation", 0x6060, 0, I8),
        var("modes display", 0x6061, 0, I8, "ro"),
        var("position actual", 0x6064, 0, I32, "ro"),
        var("velocity actual", 0x606C, 0, I32, "ro"),
        var("target torque", 0x6071, 0, I16),
        var("max torque", 0x6072, 0, U16, "rw", 1000),
        var("rated torque", 0x6076, 0, U32, "ro", RATED_TORQUE_MNM),
        var("torque actual", 0x6077, 0, I16, "ro"),
        var("quick stop deceleration", 0x6085, 0, U32, "rw", 100_000),
        var("SI unit velocity", 0x60A9, 0, U32, "rw", SI_UNIT_VELOCITY),
        var("target velocity", 0x60FF, 0, I32),
    ]:
        d.add_object(v)
    consumer = od.ODArray("consumer heartbeat", 0x1016)
    consumer.add_member(var("count", 0x1016, 0, U8, "ro", 1))
    consumer.add_member(var("consumer 1", 0x1016, 1, U32))
    d.add_object(consumer)
    d.add_object(record("interpolation period", 0x60C2, {
        0: ("count", U8, 2), 1: ("value", U8, 1), 2: ("index", I8, -3)}))
    for n in range(4):
        for base, cob in ((0x1400, 0x200), (0x1800, 0x180)):
            rx = base == 0x1400
            # Factory state: RPDO1 and TPDO1 on, and TPDO3 (statusword, event-driven every
            # 100 ms) as some drives ship it; the others off.
            on = n == 0 or (not rx and n == 2)
            subs = {0: ("count", U8, 5),
                    1: ("cob id", U32, (0 if on else 0x8000_0000) | (cob + 0x100 * n + node)),
                    2: ("type", U8, 255 if (rx or n == 2) else 1),
                    3: ("inhibit", U16, 0),
                    5: ("event timer", U16, 100 if (not rx and n == 2) else 0)}
            d.add_object(record("pdo comm", base + n, subs))
            mapping = {0: ("count", U8, 1 if n in (0, 2) else 0)}
            for s in range(1, 9):
                mapping[s] = ("entry", U32, (0x6040_0010 if rx else 0x6041_0010) if s == 1 and n in (0, 2) else 0)
            d.add_object(record("pdo map", base + 0x200 + n, mapping, count_writable=True))
    return d


class Drive:
    """One CiA 402 drive: state machine, PDOs, watchdogs and motor."""

    def __init__(self, network, node, faults, lock):
        self.id = node
        self.lock = lock
        self.faults = [list(f) for f in faults]  # [kind, seconds, fired]
        self.node = canopen.LocalNode(node, dictionary(node))
        self.variables = {}
        network.add_node(self.node)
        self.network = network
        # Heartbeats come from our own timer: python-canopen's producer needs the
        # kernel's CAN broadcast manager, which the test VM does not load.
        self.node._write_callbacks.remove(self.node.nmt.on_write)
        self.node.add_write_callback(self.on_write)
        self.node.add_read_callback(self.on_read)
        network.subscribe(0, self.on_nmt)
        network.subscribe(0x80, self.on_sync)
        for cob in (0x200, 0x300, 0x400, 0x500):
            network.subscribe(cob + node, self.on_rpdo)
        self.stats = {"syncs": 0, "tpdos": 0, "dropped": 0, "rpdos": 0, "quick stops": 0,
                      "cut ramps": 0, "max age ms": 0}
        self.power_on()

    # -- object dictionary access ---------------------------------------------------
    def variable(self, index, sub):
        key = (index, sub)
        obj = self.variables.get(key)
        if obj is None:
            obj = self.node.object_dictionary[index]
            if not isinstance(obj, od.ODVariable):
                obj = obj[sub]
            self.variables[key] = obj
        return obj

    def get(self, index, sub=0):
        """A value as stored (what the SDO server serves), without the read callbacks."""
        obj = self.variable(index, sub)
        raw = self.node.data_store.get(index, {}).get(sub)
        return obj.default if raw is None else obj.decode_raw(raw)

    def put(self, index, sub, value):
        self.node.data_store.setdefault(index, {})[sub] = self.variable(index, sub).encode_raw(value)

    def power_on(self, keep_application=False):
        saved = {} if not keep_application else {
            i: s for i, s in self.node.data_store.items() if i >= 0x2000}
        self.node.data_store.clear()
        self.node.data_store.update(saved)
        self.state = "switch on disabled"
        self.put(0x6041, 0, SW[self.state])
        self.cw = 0
        self.omega = 0.0  # motor rad/s
        self.angle = 0.0  # motor rad
        self.torque = 0.0  # N m applied
        self.stepped_to = time.monotonic()
        self.ramp = None  # (start time, start velocity units, deceleration units/s)
        self.gateway_seen = None
        self.watchdog_tripped = False
        self.last_rpdo = None
        self.next_heartbeat = None
        self.heartbeat_stopped = False
        self.enabled_at = None
        self.sync_count = 0
        self.next_tpdo_event = {}
        self.node.nmt._state = 0
        self.network.send_message(0x700 + self.id, bytes([0]))  # boot-up
        self.node.nmt._state = 127  # pre-operational
        self.next_heartbeat = time.monotonic()

    def on_read(self, index, subindex, **_):
        if index == 0x6041:
            return SW[self.state]
        if index == 0x6061:
            return self.get(0x6060)
        return None

    def on_write(self, index, subindex, data, **_):
        if index == 0x6041:
            raise SdoAbortedError(0x06010002)
        if index == 0x6040:
            (cw,) = struct.unpack_from("<H", data)
            with self.lock:
                self.controlword(cw, time.monotonic())
        if index == 0x6060:
            self.put(0x6061, 0, self.variable(0x6060, 0).decode_raw(data))
        if index == 0x1016 and subindex == 1:
            self.gateway_seen = None
            self.watchdog_tripped = False

    # -- NMT, heartbeat -----------------------------------------------------------
    def on_nmt(self, can_id, data, timestamp):
        cmd, target = data[0], data[1]
        if target not in (0, self.id):
            return
        with self.lock:
            if cmd in (0x81, 0x82):
                self.power_on(keep_application=cmd == 0x82)
            elif cmd == 0x80 or cmd == 0x02:
                self.next_tpdo_event = {}

    def on_heartbeat(self, node, state, now):
        consumer = self.get(0x1016, 1)
        if (consumer >> 16) & 0x7F == node and consumer & 0xFFFF:
            self.gateway_seen = now

    # -- CiA 402 ------------------------------------------------------------------
    def set_state(self, s, now):
        if s == self.state:
            return
        if s == "enabled" and self.enabled_at is None:
            self.enabled_at = now
        if s == "quick stop":
            self.stats["quick stops"] += 1
            option = self.get(0x605A)
            if option <= 0:  # disable drive function: coast
                s = "switch on disabled"
            else:
                self.ramp = (now, self.velocity_units(), max(1, self.get(0x6085)))
        if self.state == "quick stop" and s == "switch on disabled" and self.ramp_left(now) > 0:
            self.stats["cut ramps"] += 1
        if s != "quick stop":
            self.ramp = None
        self.state = s
        self.put(0x6041, 0, SW[s])

    def fault(self, code, now, emcy=True):
        self.set_state("fault", now)
        self.put(0x603F, 0, code)
        self.put(0x1001, 0, 0x01)
        if emcy:
            self.node.emcy.send(code, 0x01)

    def controlword(self, cw, now):
        prev, self.cw = self.cw, cw
        s = self.state
        if s == "fault":
            if cw & 0x80 and not prev & 0x80:
                self.put(0x603F, 0, 0)
                self.put(0x1001, 0, 0)
                self.set_state("switch on disabled", now)
                self.node.emcy.send(0x0000, 0)
            return
        if cw & 0x80:
            return
        nxt = None
        if not cw & 0x02:  # disable voltage
            nxt = "switch on disabled"
        elif not cw & 0x04:  # quick stop
            nxt = {"enabled": "quick stop", "ready": "switch on disabled",
                   "switched on": "switch on disabled"}.get(s)
        elif (cw & 0x0F) == 0x06:  # shutdown
            nxt = {"switch on disabled": "ready", "switched on": "ready",
                   "enabled": "ready"}.get(s)
        elif (cw & 0x0F) == 0x07:  # switch on / disable operation
            nxt = {"ready": "switched on", "enabled": "switched on"}.get(s)
        elif (cw & 0x0F) == 0x0F:  # enable operation
            nxt = {"ready": "enabled", "switched on": "enabled"}.get(s)
        if nxt:
            self.set_state(nxt, now)

    def connection_lost(self, now):
        self.node.emcy.send(EMCY_HEARTBEAT, 0x11)
        option = self.get(0x6007)
        if option == 1:
            self.fault(EMCY_HEARTBEAT, now, emcy=False)
        elif option == 2:
            self.set_state("switch on disabled", now)
        elif option == 3:
            if self.state == "enabled":
                self.set_state("quick stop", now)
            elif self.state in ("ready", "switched on"):
                self.set_state("switch on disabled", now)

    # -- motor --------------------------------------------------------------------
    def velocity_units(self):
        rpm = self.omega * 60.0 / (2 * math.pi)
        return int(round(rpm * UNITS_PER_RPM))

    def ramp_left(self, now):
        if self.ramp is None:
            return 0
        t0, v0, decel = self.ramp
        mag = max(0.0, abs(v0) - decel * (now - t0))
        return math.copysign(mag, v0)

    def operational(self):
        return self.node.nmt._state == 5

    def advance(self, now):
        """Step the motor from the last step to now, and end a finished quick stop."""
        dt = now - self.stepped_to
        if dt > 0:
            self.step_motor(dt, now)
            self.stepped_to = now
        if self.state == "quick stop" and self.ramp_left(now) == 0:
            option = self.get(0x605A)
            if 1 <= option <= 4:
                self.set_state("switch on disabled", now)

    def step_motor(self, dt, now):
        """Advance the motor by dt: torque modes apply the target torque, velocity mode
        and the quick-stop ramp run an ideal speed loop (the torque that reaches the
        reference at the step's end), both limited by 0x6072."""
        limit = self.get(0x6072) / 1000.0 * RATED_TORQUE_MNM / 1000.0
        mode = self.get(0x6060)
        e = math.exp(-dt * MOTOR_B / MOTOR_J)
        reference = None
        torque = 0.0
        if self.state == "enabled" and self.operational():
            if mode in (4, 10):
                torque = self.get(0x6071) / 1000.0 * RATED_TORQUE_MNM / 1000.0
            elif mode == 9:
                reference = self.get(0x60FF)
        elif self.state == "quick stop":
            reference = self.ramp_left(now)
        if reference is not None:
            w_ref = reference / UNITS_PER_RPM * 2 * math.pi / 60.0
            torque = MOTOR_B * (w_ref - self.omega * e) / (1.0 - e)
        self.torque = max(-limit, min(limit, torque))
        w_ss = self.torque / MOTOR_B
        w_new = w_ss + (self.omega - w_ss) * e
        self.angle += 0.5 * (self.omega + w_new) * dt
        self.omega = w_new
        self.put(0x606C, 0, self.velocity_units())
        inc = int(round(self.angle / (2 * math.pi) * ENCODER_PER_REV))
        self.put(0x6064, 0, (inc + 2**31) % 2**32 - 2**31)
        rated = RATED_TORQUE_MNM / 1000.0
        self.put(0x6077, 0, int(round(self.torque / rated * 1000.0)))
        self.put(0x6041, 0, SW[self.state])

    # -- PDOs ---------------------------------------------------------------------
    def pdo_cob(self, comm):
        cob = self.get(comm, 1)
        return None if cob & 0x8000_0000 else cob & 0x7FF

    def on_rpdo(self, can_id, data, timestamp):
        with self.lock:
            if not self.operational():
                return  # PDOs only in NMT operational
            self.advance(time.monotonic())
            for n in range(4):
                if self.pdo_cob(0x1400 + n) != can_id:
                    continue
                self.stats["rpdos"] += 1
                self.last_rpdo = time.monotonic()
                bit = 0
                cw = None
                for s in range(1, self.get(0x1600 + n, 0) + 1):
                    entry = self.get(0x1600 + n, s)
                    index, sub, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
                    chunk = bytes(data[bit // 8:(bit + bits) // 8])
                    if len(chunk) * 8 < bits:
                        return
                    obj = self.node.object_dictionary[index]
                    if not isinstance(obj, od.ODVariable):
                        obj = obj[sub]
                    value = obj.decode_raw(chunk)
                    if index == 0x6040:
                        cw = value
                    else:
                        self.put(index, sub, value)
                    bit += bits
                if cw is not None:
                    self.controlword(cw, self.last_rpdo)

    def tpdo_data(self, n):
        data = b""
        for s in range(1, self.get(0x1A00 + n, 0) + 1):
            entry = self.get(0x1A00 + n, s)
            index, sub = entry >> 16, (entry >> 8) & 0xFF
            data += self.variable(index, sub).encode_raw(self.get(index, sub))
        return data[:8]

    def on_sync(self, can_id, data, timestamp):
        with self.lock:
            self.stats["syncs"] += 1
            if not self.operational():
                return
            # The TPDOs carry the motor's state at the SYNC.
            self.advance(time.monotonic())
            self.sync_count += 1
            window = self.get(0x1007) / 1e6
            for n in range(4):
                cob = self.pdo_cob(0x1800 + n)
                kind = self.get(0x1800 + n, 2)
                if cob is None or not 1 <= kind <= 240 or self.sync_count % kind:
                    continue
                # Beyond the synchronous window a TPDO is dropped (CiA 301). The SYNC's
                # age comes from its receive time stamp; a stamp that makes no sense (none,
                # or from another clock) counts as just received.
                age = time.monotonic() - timestamp_to_monotonic(timestamp)
                if 0.0 <= age < 10.0:
                    self.stats["max age ms"] = max(self.stats["max age ms"], round(age * 1e3))
                if window and 0.0 <= age < 10.0 and age > window:
                    self.stats["dropped"] += 1
                    continue
                self.network.send_message(cob, self.tpdo_data(n))
                self.stats["tpdos"] += 1

    # -- timers -------------------------------------------------------------------
    def poll(self, now):
        self.advance(now)
        if self.enabled_at is not None:
            for f in self.faults:
                kind, after, fired = f
                if not fired and now >= self.enabled_at + after:
                    f[2] = True
                    if kind == "heartbeat-stop":
                        self.heartbeat_stopped = True
                    elif kind == "drive-fault":
                        self.fault(EMCY_OVERCURRENT, now)
        consumer = self.get(0x1016, 1)
        timeout = (consumer & 0xFFFF) / 1000.0
        if (self.gateway_seen is not None and timeout and not self.watchdog_tripped
                and now > self.gateway_seen + timeout):
            self.watchdog_tripped = True
            self.connection_lost(now)
        timer = self.get(0x1400, 5) / 1000.0
        if (self.last_rpdo is not None and timer and self.state == "enabled"
                and now > self.last_rpdo + timer):
            self.fault(EMCY_RPDO_TIMEOUT, now)
        period = self.get(0x1017) / 1000.0
        if period and self.next_heartbeat is not None and now >= self.next_heartbeat:
            self.next_heartbeat = max(self.next_heartbeat + period, now - period)
            if not self.heartbeat_stopped:
                self.network.send_message(0x700 + self.id, bytes([self.node.nmt._state]))
        if self.operational():
            for n in range(4):
                timer = self.get(0x1800 + n, 5) / 1000.0
                if self.pdo_cob(0x1800 + n) is None or self.get(0x1800 + n, 2) < 254 or not timer:
                    continue
                due = self.next_tpdo_event.setdefault(n, now)
                if now >= due:
                    self.next_tpdo_event[n] = now + timer
                    self.network.send_message(self.pdo_cob(0x1800 + n), self.tpdo_data(n))

    def summary(self):
        s = self.stats
        return (f"peer: drive {self.id}: state {self.state}, nmt {self.node.nmt.state}, "
                f"{s['syncs']} SYNC, {s['rpdos']} RPDO, {s['tpdos']} TPDO "
                f"({s['dropped']} dropped past the synchronous window; SYNCs handled at most "
                f"{s['max age ms']} ms after they arrived), "
                f"{s['quick stops']} quick stops, {s['cut ramps']} ramps cut short")


_CLOCK_OFFSET = time.time() - time.monotonic()


def timestamp_to_monotonic(timestamp):
    """python-can stamps frames with the kernel's receive time (wall clock)."""
    return timestamp - _CLOCK_OFFSET


def parse_fault(text):
    kind, rest = text.split(":", 1)
    node, after = rest.split("@", 1)
    if kind not in ("heartbeat-stop", "drive-fault"):
        raise argparse.ArgumentTypeError(f"unknown fault kind {kind!r}")
    return kind, int(node), float(after)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--channel", required=True)
    p.add_argument("--interface", default="socketcan", help="python-can interface")
    p.add_argument("--nodes", default="1,2")
    p.add_argument("--fault", type=parse_fault, action="append", default=[])
    p.add_argument("--tick-ms", type=float, default=25.0,
                   help="timer resolution (the motor is stepped to each frame's time too)")
    args = p.parse_args()
    network = canopen.Network()
    network.connect(interface=args.interface, channel=args.channel)
    lock = threading.RLock()
    drives = []
    with lock:
        for n in (int(x) for x in args.nodes.split(",")):
            faults = [(k, after, False) for (k, node, after) in args.fault if node == n]
            drives.append(Drive(network, n, faults, lock))

    def heartbeat(can_id, data, timestamp):
        now = time.monotonic()
        with lock:
            for d in drives:
                d.on_heartbeat(can_id - 0x700, data[0] if data else 0, now)

    for node in range(1, 128):
        if node not in [d.id for d in drives]:
            network.subscribe(0x700 + node, heartbeat)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    print("peer: ready", flush=True)
    next_report = time.monotonic() + 2.0
    while not stop.is_set():
        time.sleep(args.tick_ms / 1000.0)
        if time.monotonic() >= next_report:
            next_report += 2.0
            for d in drives:
                print(d.summary(), file=sys.stderr, flush=True)
        now = time.monotonic()
        with lock:
            for d in drives:
                d.poll(now)
    for d in drives:
        print(d.summary(), flush=True)
    network.disconnect()


if __name__ == "__main__":
    sys.exit(main())
