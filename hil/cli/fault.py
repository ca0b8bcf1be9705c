"""`hil fault --bus SPEC KIND`: a rogue node on a live bus.

Kinds:
  flood    highest-priority frames (ID 0x000, 8 bytes) at --rate per second: bus load and arbitration pressure
  fuzz     random frames: random payloads and DLCs on the rig's own IDs, and random unknown IDs
  spoof    frames of --message with plausible payloads but a wrong CRC (a node impersonating another)
  spoof-valid  a node that knows the protocol: after each genuine frame of --message, a frame with the next
           alive counter and a valid CRC carrying --set values (default: iq* -40 A for MCU_CurrentCmd,
           500 rpm for VCU_SpeedRequest); E2E alone cannot tell it from the genuine sender. It keeps pace:
           a genuine frame older than half the message's period when it gets to it (a backlog, a loaded
           host) is not answered, only fresh ones (an answer to an old frame would carry a stale counter)
  stale    replays the last frame it heard of --message again and again (a frozen counter)

With --secoc-key FILE the rogue speaks the authenticated profile with the key in FILE (give it a wrong key: a
node without the right one); spoof-valid then sends the genuine frame's freshness value + 1.

Frame-level faults of the daemons' own traffic (drop, delay, corrupt, counter, silence) belong to the sender
and are scenario events (README, "Faults"); this command adds the faults a third node can cause.
Every loop is bounded by --duration and --count.
"""

from __future__ import annotations

import argparse
import random
import sys
import time
from collections.abc import Sequence

import can

from hil.cli.common import EXIT_OK, OneLineParser, add_dbc_args, number, run_main

KINDS = ("flood", "fuzz", "spoof", "spoof-valid", "stale")
SPOOF_DEFAULTS = {"MCU_CurrentCmd": {"CurrentCmd_IqRef": -40.0}, "VCU_SpeedRequest": {"SpeedReq_Speed": 500.0}}


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="hil fault", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n", 2)[2])
    p.add_argument("kind", choices=KINDS, help="what to inject")
    p.add_argument("--bus", required=True, metavar="SPEC", help="the bus (as for hil-plant)")
    p.add_argument("--duration", type=number(gt=0, le=86_400), default=1.0, metavar="S", help="how long (default 1 s)")
    p.add_argument("--rate", type=number(gt=0, le=1e7), default=1000.0, metavar="HZ", help="frames per second (default 1000)")
    p.add_argument("--count", type=number(ge=1, integer=True), default=100_000, metavar="N", help="at most N frames (default 100000)")
    p.add_argument("--message", default="MCU_CurrentCmd", metavar="NAME",
                   help="message for spoof/stale (default MCU_CurrentCmd)")
    p.add_argument("--delay", type=number(ge=0, le=3600), default=0.0, metavar="S", help="wait S seconds before starting")
    p.add_argument("--seed", type=number(integer=True), default=0, help="random seed (fuzz, spoof)")
    p.add_argument("--after", type=number(ge=0, integer=True), default=0, metavar="N",
                   help="spoof-valid: let N genuine frames of --message pass before answering them")
    p.add_argument("--set", action="append", default=[], metavar="SIGNAL=VALUE",
                   help="spoof-valid: a signal value the rogue frames carry (repeatable)")
    add_dbc_args(p, secoc=True)
    return p


def _body(args: argparse.Namespace) -> int:
    from hil.canbus.bus import open_bus
    from hil.canbus.codec import dbc_path, open_codec
    from hil.errors import ConfigError

    codec = open_codec(dbc_path(args.dbc, args.fd, args.secoc_key is not None), args.secoc_key)
    if args.kind in ("spoof", "spoof-valid", "stale") and args.message not in codec.message_names:
        raise ConfigError(f"--message {args.message!r}: not in the DBC (known: {', '.join(codec.message_names)})")
    if args.kind == "spoof-valid":
        return _spoof_valid(args, codec)
    rng = random.Random(args.seed)
    our_ids = [codec.frame_id(n) for n in codec.message_names]
    bus = open_bus(args.bus, fd=codec.profile.is_fd)
    sent = errors = 0
    try:
        time.sleep(args.delay)
        stale: can.Message | None = None
        if args.kind == "stale":
            target = codec.frame_id(args.message)
            end = time.monotonic() + 5.0
            while stale is None and time.monotonic() < end:
                m = bus.recv(0.1)
                if m is not None and m.arbitration_id == target:
                    stale = m
            if stale is None:
                print(f"hil fault: error: heard no {args.message} within 5 s", file=sys.stderr)
                return 2
        period = 1.0 / args.rate
        t0 = time.monotonic()
        while sent < args.count and time.monotonic() - t0 < args.duration:
            if args.kind == "flood":
                msg = can.Message(arbitration_id=0x000, data=bytes(8), is_extended_id=False)
            elif args.kind == "fuzz":
                if rng.random() < 0.7:
                    fid = rng.choice(our_ids)
                else:
                    fid = rng.randrange(0x001, 0x7FF)
                dlc = rng.choice((0, 1, 4, 7, 8, 8, 8))
                msg = can.Message(arbitration_id=fid, data=bytes(rng.randrange(256) for _ in range(dlc)),
                                  is_extended_id=False)
            elif args.kind == "spoof":
                enc = codec.encoder(args.message)
                info = codec.initial_values(args.message)
                good = enc.encode(info)
                msg = can.Message(arbitration_id=good.arbitration_id, data=bytearray(good.data),
                                  is_extended_id=False)
                msg.data[0] ^= 0xFF  # the CRC byte
            else:
                assert stale is not None
                msg = can.Message(arbitration_id=stale.arbitration_id, data=stale.data, is_extended_id=False,
                                  is_fd=stale.is_fd, bitrate_switch=stale.bitrate_switch)
            try:
                bus.send(msg, timeout=0.001)
                sent += 1
            except (can.CanError, OSError):
                errors += 1
            next_t = t0 + sent * period
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
    finally:
        bus.shutdown()
    print(f"hil fault: {args.kind}: sent {sent} frames in {time.monotonic() - t0:.2f} s"
          + (f", {errors} send errors" if errors else ""))
    return EXIT_OK


def _overrides(args: argparse.Namespace, codec) -> dict[str, float]:
    from hil.errors import ConfigError

    values = dict(SPOOF_DEFAULTS.get(args.message, {}))
    known = {sig.name for sig in codec.db.get_message_by_name(args.message).signals}
    for item in args.set:
        name, sep, text = item.partition("=")
        try:
            value = float(text)
        except ValueError:
            value = float("nan")
        if not sep or value != value or abs(value) == float("inf"):
            raise ConfigError(f"--set {item!r}: expected SIGNAL=NUMBER")
        if name not in known:
            raise ConfigError(f"--set {item!r}: {args.message} has no signal {name!r}")
        values[name] = value
    return values


def _spoof_valid(args: argparse.Namespace, codec) -> int:
    """Answer each genuine frame of --message with a rogue one: next counter, valid CRC, --set values."""
    from hil.canbus.bus import open_bus
    from hil.canbus.e2e import COUNTER_MODULO
    from hil.canbus.secoc import AUTHENTIC_BYTES, FV_BYTES

    overrides = _overrides(args, codec)
    target, enc = codec.frame_id(args.message), codec.encoder(args.message)
    stale_s = 0.5 * codec.cycle_time_s(args.message)  # a genuine frame older than this is not answered
    # its own ID is the genuine sender's too: only the echoes of its own frames are dropped (udp_multicast)
    bus = open_bus(args.bus, fd=codec.profile.is_fd, own_tx_ids={target})
    sent = errors = heard = 0
    t0 = time.monotonic()
    try:
        time.sleep(args.delay)
        print(f"hil fault: spoof-valid: listening for {args.message}", file=sys.stderr, flush=True)
        t0 = time.monotonic()
        while sent < args.count and (left := args.duration - (time.monotonic() - t0)) > 0:
            genuine = bus.recv(min(left, 0.1))
            if genuine is None or genuine.arbitration_id != target or genuine.is_extended_id:
                continue
            decoded = codec.decode(genuine)
            if decoded is None or decoded.counter is None or not decoded.crc_ok:
                continue
            heard += 1
            if heard <= args.after or (genuine.timestamp and time.time() - genuine.timestamp > stale_s):
                continue
            if codec.secured:  # the best a node without the key can do: the next freshness value
                enc.next_fv = int.from_bytes(genuine.data[AUTHENTIC_BYTES:AUTHENTIC_BYTES + FV_BYTES], "little") + 1
            rogue = enc.encode({**decoded.values, **overrides}, counter=(decoded.counter + 1) % COUNTER_MODULO)
            try:
                bus.send(rogue, timeout=0.001)
                sent += 1
            except (can.CanError, OSError):
                errors += 1
    finally:
        bus.shutdown()
    print(f"hil fault: spoof-valid: sent {sent} frames of {args.message} in {time.monotonic() - t0:.2f} s"
          + (f", {errors} send errors" if errors else ""))
    return EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    return run_main(_body, build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
