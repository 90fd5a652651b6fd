#!/usr/bin/env python3
"""A perception process in Python: stands in for `dpdl-perception --backend oracle`.

For every camera frame it views the RGB image in shared memory as a numpy array (no copy),
takes the joint state and world truth of the frame's control tick and the pixel counts of
its segmentation image (for obj-detected and obj-tracked), computes the kitchen's
ground-truth predicates (a port of crates/kitchen/src/predicates.rs) and publishes one
`PredicateState` in the domain's fact order. A learned backend would replace `Oracle` and
read `rgb` instead of the truth.

    pip install iceoryx2==0.10.0 numpy
    scripts/run-pipeline --role "perception=python3 examples/python/oracle_perception.py \\
        --config {config} --prefix {prefix}"

The fact order and its table hash come from `dpdl-arbiter facts` (JSON), so this file
knows the domain's vocabulary, never its grounding.
"""

import argparse
import json
import math
import pathlib
import subprocess
import sys
import time
import tomllib

import numpy as np

import dpdl_wire as wire

# Frames held while waiting for their tick's state (below the reader's borrow limit).
MAX_HELD_FRAMES = wire.MAX_BORROWED - 1
# Ticks of joint states and truths kept while waiting for their frame.
KEEP_TICKS = 64


def log(msg):
    print(f"oracle_perception.py: {msg}", file=sys.stderr, flush=True)


# --- small vector helpers (3-tuples) -------------------------------------------------------


def sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def rotation_columns(q):
    """The rotated x, y and z axes of the unit quaternion `q` = (x, y, z, w)."""
    x, y, z, w = q
    n = math.sqrt(x * x + y * y + z * z + w * w) or 1.0
    x, y, z, w = x / n, y / n, z / n, w / n
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)),
        (2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)),
        (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)),
    )


def half_extent_along(half, axes, a):
    """How far a box (half sizes `half`, rotated axes `axes`) reaches from its centre along `a`."""
    return sum(abs(dot(axes[i], a)) * half[i] for i in range(3))


class Pose:
    def __init__(self, wire_pose):
        self.t = tuple(wire_pose.position_m)
        self.axes = rotation_columns(tuple(wire_pose.orientation_xyzw))

    def to_local(self, p):
        d = sub(p, self.t)
        return tuple(dot(ax, d) for ax in self.axes)


class Oracle:
    """The kitchen's ground-truth predicates from the sim's privileged state."""

    def __init__(self, scene, facts):
        self.scene = scene
        self.th = scene["predicates"]
        self.names = [o["name"] for o in scene["objects"]]
        self.sizes = [tuple(o["size_m"]) for o in scene["objects"]]
        self.facts = facts
        self.last_seen_ns = [None] * len(self.names)
        self.last_frame_ns = None
        for predicate, args in facts:
            if not self.knows(predicate, args):
                raise SystemExit(f"the oracle cannot compute ({predicate} {' '.join(args)})")

    KNOWN = {
        0: {"gripper-open", "arm-free", "arm-moving", "arm-in-driving-posture",
            "arm-above-counter", "arm-in-front-of-drawer", "arm-near-handle",
            "arm-around-handle-loose", "arm-clear-above-counter", "arm-over-drawer",
            "arm-in-drawer", "drawer-open", "drawer-closed", "drawer-open-and-detached"},
        1: {"arm-in-approach-region", "arm-around", "arm-near", "attached",
            "obj-clear-above-counter", "obj-over-drawer", "obj-in-drawer", "obj-on-counter",
            "obj-detected", "obj-tracked"},
    }
    THING_OR_HANDLE = {"arm-in-approach-region", "arm-around", "attached"}

    def knows(self, predicate, args):
        if predicate not in self.KNOWN.get(len(args), ()):
            return False
        if not args:
            return True
        if args[0] == "drawer_handle":
            return predicate in self.THING_OR_HANDLE
        return args[0] in self.names

    # Geometry of the scene (crates/kitchen/src/scene.rs).
    def counter_top(self):
        c = self.scene["counter"]
        return c["center_m"][2] + c["size_m"][2] / 2

    def over_counter(self, p):
        c = self.scene["counter"]
        return all(abs(p[i] - c["center_m"][i]) <= c["size_m"][i] / 2 for i in (0, 1))

    def drawer_center(self, opening):
        c = self.scene["drawer"]["closed_center_m"]
        return (c[0] - opening, c[1], c[2])

    def handle_center(self, opening):
        d = self.scene["drawer"]
        c = self.drawer_center(opening)
        return (c[0] - (d["size_m"][0] / 2 + d["handle_standoff_m"]), c[1], c[2])

    def over_drawer_interior(self, p, opening):
        d = self.scene["drawer"]
        c = self.drawer_center(opening)
        return all(abs(p[i] - c[i]) <= d["size_m"][i] / 2 - d["wall_m"] for i in (0, 1))

    def drawer_top(self, opening):
        return self.drawer_center(opening)[2] + self.scene["drawer"]["size_m"][2] / 2

    def drawer_floor(self, opening):
        d = self.scene["drawer"]
        return self.drawer_center(opening)[2] - d["size_m"][2] / 2 + d["wall_m"]

    def visible_pixels(self, seg):
        """Pixels of each object's id in a segmentation frame (crates/kitchen/src/sightings.rs)."""
        counts = np.bincount(seg.ravel(), minlength=256)
        return [int(counts[o["seg_id"]]) for o in self.scene["objects"]]

    def see(self, sim_time_ns, visible_px, frame_px):
        """obj-detected (enough of the object's pixels in this frame) and obj-tracked
        (detected at most tracked_hold_s ago); sim time going back forgets every sighting."""
        if self.last_frame_ns is not None and sim_time_ns < self.last_frame_ns:
            self.last_seen_ns = [None] * len(self.names)
        self.last_frame_ns = sim_time_ns
        min_px = self.th["detected_min_fraction"] * frame_px
        hold_ns = round(self.th["tracked_hold_s"] * 1e9)
        detected, tracked = [], []
        for k, n in enumerate(visible_px):
            d = n > 0 and n >= min_px
            if d:
                self.last_seen_ns[k] = sim_time_ns
            last = self.last_seen_ns[k]
            detected.append(d)
            tracked.append(last is not None and sim_time_ns - last <= hold_ns)
        return detected, tracked

    def evaluate(self, js, wt, sightings):
        """One probability (0 or 1) per fact, in wire order; `sightings` is what `see`
        returned for the frame."""
        th = self.th
        n = len(self.names)
        if wt.object_count < n:
            return [0.0] * len(self.facts)  # objects missing from the truth read as false
        objects = [Pose(wt.object_pose[i]) for i in range(n)]
        tcp = Pose(wt.tcp_pose)
        p = tcp.t
        opening = wt.drawer_opening_m
        gripper = wt.gripper_opening_m
        attached = None if wt.attached_object == wire.NO_OBJECT else wt.attached_object
        handle = self.handle_center(opening)
        top = self.counter_top()
        home = self.scene["robot"]["home"]
        d_handle = sub(p, handle)

        def half_z(i):
            return half_extent_along([s / 2 for s in self.sizes[i]], objects[i].axes, (0, 0, 1))

        def bottom(i):
            return objects[i].t[2] - half_z(i)

        def around(thing):
            close, approach = tcp.axes[1], tcp.axes[2]
            if thing == "handle":
                centre = handle
                r = self.scene["drawer"]["handle_diameter_m"] / 2
                half_close = half_depth = r
            else:
                centre = objects[thing].t
                half = [s / 2 for s in self.sizes[thing]]
                half_close = half_extent_along(half, objects[thing].axes, close)
                half_depth = half_extent_along(half, objects[thing].axes, approach)
            local = tcp.to_local(centre)
            return (abs(local[0]) <= 0.03
                    and abs(local[1]) + half_close <= gripper / 2 + th["around_slack_m"]
                    and abs(local[2]) <= half_depth + th["around_slack_m"])

        def lateral(a, b):
            return math.hypot(a[0] - b[0], a[1] - b[1])

        def within(v, lo, hi):
            return lo <= v <= hi

        def value(predicate, args):
            if not args:
                if predicate == "gripper-open":
                    return gripper >= th["gripper_open_min_m"]
                if predicate == "arm-free":
                    return attached is None
                if predicate == "arm-moving":
                    return any(abs(v) > th["moving_min_rad_s"] for v in js.velocity[:7])
                if predicate == "arm-in-driving-posture":
                    return all(abs(q - h) <= th["driving_posture_tolerance_rad"]
                               for q, h in zip(js.position[:7], home[:7]))
                if predicate == "arm-above-counter":
                    return self.over_counter(p) and p[2] > top
                if predicate == "arm-in-front-of-drawer":
                    lo, hi = -th["handle_lateral_m"], th["handle_approach_max_m"]
                    return (within(handle[0] - p[0], lo, hi) and within(p[2] - handle[2], lo, hi)
                            and abs(p[1] - handle[1]) <= th["handle_lateral_m"])
                if predicate == "arm-near-handle":
                    return math.sqrt(dot(d_handle, d_handle)) <= th["near_handle_m"]
                if predicate == "arm-around-handle-loose":
                    return (math.sqrt(dot(d_handle, d_handle)) <= 0.03
                            and abs(tcp.axes[1][1]) > 0.5)
                if predicate == "arm-clear-above-counter":
                    return self.over_counter(p) and p[2] >= top + th["arm_clear_height_m"]
                if predicate == "arm-over-drawer":
                    return (self.over_drawer_interior(p, opening)
                            and p[2] > self.drawer_top(opening) + 0.03)
                if predicate == "arm-in-drawer":
                    return (self.over_drawer_interior(p, opening)
                            and p[2] <= self.drawer_top(opening) + 0.03)
                if predicate == "drawer-open":
                    return opening >= th["drawer_open_min_m"]
                if predicate == "drawer-closed":
                    return opening <= th["drawer_closed_max_m"]
                if predicate == "drawer-open-and-detached":
                    return opening >= th["drawer_open_min_m"] and attached != n
            thing = "handle" if args[0] == "drawer_handle" else self.names.index(args[0])
            if predicate == "attached":
                return attached == (n if thing == "handle" else thing)
            if predicate == "arm-around":
                return around(thing)
            if predicate == "arm-in-approach-region" and thing == "handle":
                return (within(p[2] - handle[2], th["handle_approach_min_m"],
                               th["handle_approach_max_m"])
                        and lateral(p, handle) <= th["handle_lateral_m"])
            o = objects[thing].t
            if predicate == "arm-in-approach-region":
                above = p[2] - (o[2] + self.sizes[thing][2] / 2)
                return (within(above, th["approach_height_min_m"], th["approach_height_max_m"])
                        and lateral(p, o) <= th["approach_lateral_m"])
            if predicate == "arm-near":
                obj_top = o[2] + self.sizes[thing][2] / 2
                return (lateral(p, o) <= th["near_object_m"] and p[2] >= o[2]
                        and p[2] <= obj_top + th["approach_height_max_m"])
            if predicate == "obj-clear-above-counter":
                return (self.over_counter(o) and not self.over_drawer_interior(o, opening)
                        and bottom(thing) >= top + th["obj_clear_height_m"])
            if predicate == "obj-over-drawer":
                return self.over_drawer_interior(o, opening) and bottom(thing) > self.drawer_top(opening)
            if predicate == "obj-in-drawer":
                b = bottom(thing)
                return (self.over_drawer_interior(o, opening)
                        and b >= self.drawer_floor(opening) - th["rest_tolerance_m"]
                        and b <= self.drawer_top(opening))
            if predicate == "obj-on-counter":
                return self.over_counter(o) and abs(bottom(thing) - top) <= th["rest_tolerance_m"]
            if predicate == "obj-detected":
                return sightings[0][thing]
            if predicate == "obj-tracked":
                return sightings[1][thing]
            raise AssertionError(f"unchecked predicate {predicate}")

        return [1.0 if value(pr, args) else 0.0 for pr, args in self.facts]


def image_view(sample):
    """The frame's pixels as an (height, width, 3) uint8 array over the shared memory."""
    h = sample.user_header().contents
    pixels = sample.payload()
    flat = np.frombuffer(pixels.as_memory_view(), dtype=np.uint8)
    rows = flat[: h.height * h.row_stride_bytes].reshape(h.height, h.row_stride_bytes)
    rgb = rows[:, : h.width * 3].reshape(h.height, h.width, 3)
    assert rgb.ctypes.data == pixels.as_ptr(), "the view must not be a copy"
    return rgb


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="config/pipeline.toml", help="pipeline configuration")
    ap.add_argument("--scene", help="kitchen scene (default: the configuration's `scene`)")
    ap.add_argument("--prefix", help="service prefix (default: the configuration's)")
    ap.add_argument("--arbiter", default="target/release/dpdl-arbiter",
                    help="dpdl-arbiter, asked for the ground fact table")
    args = ap.parse_args()

    config_path = pathlib.Path(args.config)
    config = tomllib.loads(config_path.read_text())
    scene_path = pathlib.Path(args.scene) if args.scene else config_path.parent / config["scene"]
    scene = tomllib.loads(scene_path.read_text())
    prefix = args.prefix or config["prefix"]
    table = json.loads(subprocess.run(
        [args.arbiter, "--config", args.config, "facts"],
        check=True, capture_output=True, text=True).stdout)
    facts = [(f["predicate"], tuple(f["args"])) for f in table["facts"]]
    if len(facts) > wire.MAX_PREDICATES:
        raise SystemExit(f"{len(facts)} ground facts; the wire carries {wire.MAX_PREDICATES}")
    oracle = Oracle(scene, facts)

    ports = wire.Ports(prefix, "perception")
    # The segmentation's reader first: a supervisor takes the RGB subscriber as "perception
    # is listening", and images have no history for a late reader.
    segs = ports.image_reader(wire.CAMERA_SEG, 4)
    frames = ports.image_reader(wire.CAMERA_RGB, 4)
    joints = ports.queue_reader(wire.JOINT_STATE, wire.JointState)
    truths = ports.queue_reader(wire.WORLD_TRUTH, wire.WorldTruth)
    predicates = ports.state_writer(wire.PREDICATES, wire.PredicateState)
    waitset = ports.waitset()
    guards = [waitset.attach_notification(r.listener) for r in (frames, segs, truths)]
    guards.append(waitset.attach_notification(predicates.connect_listener))
    log(f"{len(facts)} ground facts, table hash {table['table_hash']:#018x}, prefix {prefix}")

    by_tick_joints, by_tick_truth = {}, {}
    by_tick_visible = {}  # each segmentation frame reduced to its objects' pixel counts
    pending = []  # frames waiting for their tick's state, still in shared memory
    published = 0
    compute_us = []
    while True:
        _, result = waitset.wait_and_process_with_timeout(wire.iox2.Duration.from_millis(500))
        if result in (wire.iox2.WaitSetRunResult.TerminationRequest,
                      wire.iox2.WaitSetRunResult.Interrupt):
            break
        predicates.serve_late_joiners()
        # Fixed-size messages are copied out (a few hundred bytes); images are not.
        for s in joints.receive():
            j = wire.JointState.from_buffer_copy(s.payload().contents)
            by_tick_joints[j.header.trace.sim_tick] = j
        for s in truths.receive():
            t = wire.WorldTruth.from_buffer_copy(s.payload().contents)
            by_tick_truth[t.header.trace.sim_tick] = t
        for f in segs.receive():
            h = f.user_header().contents
            if h.encoding != wire.SEG_U8:
                raise SystemExit(f"camera/seg: encoding {h.encoding}, expected SegU8")
            flat = np.frombuffer(f.payload().as_memory_view(), dtype=np.uint8)
            rows = flat[: h.height * h.row_stride_bytes].reshape(h.height, h.row_stride_bytes)
            by_tick_visible[h.header.trace.sim_tick] = oracle.visible_pixels(rows[:, : h.width])
            del flat, rows, f
        for f in frames.receive():
            if len(pending) >= MAX_HELD_FRAMES:
                pending.pop(0)  # a reader holds only a few samples: the oldest goes
            pending.append(f)
        waiting = []
        for f in pending:
            h = f.user_header().contents
            tick = h.header.trace.sim_tick
            j, t = by_tick_joints.get(tick), by_tick_truth.get(tick)
            visible = by_tick_visible.get(tick)
            if j is None or t is None or visible is None:
                waiting.append(f)
                continue
            if h.encoding != wire.RGB8:
                raise SystemExit(f"camera/rgb: encoding {h.encoding}, expected RGB8")
            rgb = image_view(f)  # what a learned backend would read
            if published == 0:
                log(f"first frame {rgb.shape} viewed in place, mean intensity {rgb.mean():.1f}")
            started = time.perf_counter_ns()
            seen = oracle.see(h.header.sim_time_ns, visible, h.width * h.height)
            probs = oracle.evaluate(j, t, seen)
            spent_us = (time.perf_counter_ns() - started) // 1000
            msg = wire.predicate_state(table["table_hash"], probs, spent_us, h)
            compute_us.append(msg.compute_us)
            del rgb
            predicates.publish(msg)
            published += 1
        pending = waiting
        for d in (by_tick_joints, by_tick_truth, by_tick_visible):
            for k in sorted(d)[:-KEEP_TICKS]:
                del d[k]
    if compute_us:
        q = np.percentile(compute_us, [50, 99])
        log(f"predicates computed in {q[0]:.0f} us (p50), {q[1]:.0f} us (p99)")
    log(f"stopped ({published} predicate states published)")


if __name__ == "__main__":
    main()
