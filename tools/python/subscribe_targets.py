#!/usr/bin/env python3
"""Subscribe to a sepadj daemon's targets and print each frame as one JSON line.

The example of a third-party subscriber: it uses only the `cyclonedds`
package from PyPI (`scripts/python-venv.sh` installs it into build/venv) and
declares the types of daemon/idl/sepadj.idl by hand below. The JSON lines
have the format of `sepadj listen --format jsonl` (daemon/output/frame_json.h).

    CYCLONEDDS_URI=file://$PWD/config/cyclonedds-loopback.xml \\
        build/venv/bin/python tools/python/subscribe_targets.py --count 10

Exit codes: 0 when --count frames arrived (or --timeout ended a run
without --count), 3 on a timeout before --count frames.
"""
import argparse
import json
import os
import sys
import time
from dataclasses import dataclass

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.annotations import key
import cyclonedds.idl.types as types
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration


# The types of daemon/idl/sepadj.idl (module sepadj, all @final).
@dataclass
class Target(IdlStruct, typename="sepadj::Target"):
    id: types.int64
    xyz: types.array[types.float64, 3]
    covariance: types.array[types.float64, 9]  # 3x3 row-major
    rays: types.uint16
    rms_px: types.float32
    flags: types.uint32


@dataclass
class StageLatency(IdlStruct, typename="sepadj::StageLatency"):
    sync_us: types.float32
    centroid_us: types.float32
    correspond_us: types.float32
    adjust_us: types.float32
    total_us: types.float32


@dataclass
class SolverFigures(IdlStruct, typename="sepadj::SolverFigures"):
    iterations: types.uint32
    converged: bool
    sigma0: types.float64
    max_correction: types.float64
    latency: StageLatency


@dataclass
class TargetFrame(IdlStruct, typename="sepadj::TargetFrame"):
    system_id: str
    key("system_id")
    frame_sequence: types.uint64
    capture_time_ns: types.int64
    publication_time_ns: types.int64
    flags: types.uint32
    targets: types.sequence[Target]
    solver: SolverFigures


def frame_to_json(f: TargetFrame) -> dict:
    lat = f.solver.latency
    return {
        "system_id": f.system_id,
        "sequence": f.frame_sequence,
        "capture_time_ns": f.capture_time_ns,
        "publication_time_ns": f.publication_time_ns,
        "flags": f.flags,
        "targets": [{"id": t.id, "xyz": list(t.xyz), "covariance": list(t.covariance),
                     "rays": t.rays, "rms_px": t.rms_px, "flags": t.flags}
                    for t in f.targets],
        "solver": {"iterations": f.solver.iterations, "converged": f.solver.converged,
                   "sigma0": f.solver.sigma0, "max_correction": f.solver.max_correction,
                   "latency_us": {"sync": lat.sync_us, "centroid": lat.centroid_us,
                                  "correspond": lat.correspond_us, "adjust": lat.adjust_us,
                                  "total": lat.total_us}},
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--domain", type=int, default=0)
    parser.add_argument("--prefix", default="sepadj_")
    parser.add_argument("--profile", help="Cyclone DDS XML (sets CYCLONEDDS_URI)")
    parser.add_argument("--count", type=int, default=0, help="exit after N frames")
    parser.add_argument("--timeout", type=float, default=0, help="exit after S seconds")
    parser.add_argument("--best-effort", action="store_true")
    args = parser.parse_args()
    if args.profile:
        # Read by Cyclone when the first participant is created.
        os.environ["CYCLONEDDS_URI"] = "file://" + os.path.abspath(args.profile)

    participant = DomainParticipant(args.domain)
    topic = Topic(participant, args.prefix + "targets", TargetFrame)
    reliability = (Policy.Reliability.BestEffort if args.best_effort
                   else Policy.Reliability.Reliable(duration(milliseconds=100)))
    reader = DataReader(participant, topic,
                        qos=Qos(reliability, Policy.History.KeepLast(8)))
    received = 0
    end = time.monotonic() + args.timeout if args.timeout > 0 else None
    while args.count == 0 or received < args.count:
        if end is not None and time.monotonic() >= end:
            break
        frames = reader.take(N=16)
        if not frames:
            time.sleep(0.005)
            continue
        for f in frames:
            if args.count and received >= args.count:
                break
            if not isinstance(f, TargetFrame):
                continue  # an invalid sample (instance state change)
            print(json.dumps(frame_to_json(f)), flush=True)
            received += 1
    if args.count and received < args.count:
        print(f"subscribe_targets: timed out after {args.timeout:g} s with {received} of "
              f"{args.count} frames", file=sys.stderr)
        return 3
    return 0


if __name__ == "__main__":
    sys.exit(main())
