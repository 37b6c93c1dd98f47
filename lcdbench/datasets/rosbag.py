"""The `rosbag` dataset: scans and poses from a ROS 1 or ROS 2 bag (`--dataset rosbag:PATH[,KEY=VALUE...]`).

Read with the pure-Python `rosbags` library (`pip install "lcdbench[ros]"`; no ROS needed).
PATH is a ROS 1 `.bag` file, a ROS 2 bag folder (`metadata.yaml` with `.db3` or `.mcap`), or a
folder of such bags: one bag is one sequence, named after the bag. Options:

    topic=TOPIC        the sensor_msgs/PointCloud2 topic (default: the only one)
    poses=SOURCE       TOPIC: a nav_msgs/Odometry, geometry_msgs/PoseStamped or
                       PoseWithCovarianceStamped topic (default: the only such topic);
                       tf: /tf and /tf_static from world_frame to the cloud's frame;
                       FILE: a TUM (or KITTI, one pose a scan) trajectory, relative to the bag;
                       odometry: KISS-ICP over the scans (drifts; not ground truth)
    world_frame=FRAME  with poses=tf: the fixed frame (default: the root of the TF tree)
    tolerance=SECONDS  scan-pose pairing tolerance (default poses.POSE_TOLERANCE_S)
    calib=FILE         with poses=FILE: a KITTI calib.txt (relative to the bag) turning camera
                       poses into LiDAR poses (default: calib.txt beside a KITTI-format FILE)
    frame=auto|camera|lidar  with poses=FILE: the poses' frame, as for the folder dataset

Scans are stamped by their header; poses are paired with them by timestamp
(lcdbench.datasets.poses.pair_poses: interpolated between poses within the tolerance, else the
nearest within it); scans without a pose are dropped and counted. A pose topic whose frame
(Odometry's child_frame_id) is not the cloud's frame is moved onto the sensor with /tf_static
when that holds the extrinsic. Fields x, y, z and intensity (any numeric type; intensity 0 when
absent) are read from organised or unorganised clouds; non-finite points are dropped and counted.
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError, DataError
from ..dataset import RecordingDataset, RecordingSequence, file_stats, options_key
from . import poses as P
from .spec import split_spec
from .ros_messages import TFTree, cloud_points, stamp, transform_matrix

log = logging.getLogger(__name__)

ROSBAG_OPTIONS: dict[str, Any] = {"topic": None, "poses": None, "world_frame": None,
                                  "tolerance": P.POSE_TOLERANCE_S, "calib": None, "frame": "auto"}
#: Options added after the first release, at their defaults left out of a sequence's identity.
ADDED_OPTIONS: dict[str, Any] = {"calib": None, "frame": "auto"}
CLOUD_TYPE = "sensor_msgs/msg/PointCloud2"
POSE_TYPES = ("nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped")
TF_TOPICS = ("/tf", "/tf_static")
#: Bump when the cached scan index of a bag changes meaning.
INDEX_VERSION = 1


def _need_rosbags() -> None:
    try:
        import rosbags  # noqa: F401
    except ImportError:
        raise ConfigError('the rosbag dataset needs the rosbags library: pip install "lcdbench[ros]"') from None


def _bag_errors() -> tuple[type[BaseException], ...]:
    """What the rosbags readers raise on a broken or truncated bag."""
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Reader1Error
    from rosbags.rosbag2 import ReaderError as Reader2Error
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError

    return (AnyReaderError, Reader1Error, Reader2Error, SerdeError, TypesysError, OSError, ValueError, KeyError,
            EOFError, IndexError)


def _bag_files(path: Path) -> list[Path]:
    return [path] if path.is_file() else [p for p in sorted(path.iterdir()) if p.suffix in (".db3", ".mcap")]


class BagSequence(RecordingSequence):
    """One bag as a sequence: the scan index and poses are read at open, scans on demand."""

    kind = "rosbag"

    def __init__(self, bag: Path, seq_id: str, opts: dict[str, Any]) -> None:
        super().__init__(seq_id)
        self.bag = bag
        self.opts = opts
        self.pose_file: Path | None = None
        self.calib_file: Path | None = None
        self._reader = None
        self._lock = threading.Lock()
        self._index()

    # -- reading -----------------------------------------------------------------------------
    def _open(self):
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        try:
            reader = AnyReader([self.bag], default_typestore=get_typestore(Stores.LATEST))
            reader.open()
        except _bag_errors() as e:
            raise DataError(f"{self.bag}: cannot read bag ({type(e).__name__}: {e})") from None
        return reader

    def _messages(self, reader, conns, start=None, stop=None):
        try:
            for conn, t, raw in reader.messages(connections=conns, start=start, stop=stop):
                yield conn, t, reader.deserialize(raw, conn.msgtype)
        except _bag_errors() as e:
            raise DataError(f"{self.bag}: cannot read bag ({type(e).__name__}: {e})") from None

    def _index(self) -> None:
        _need_rosbags()
        reader = self._open()
        try:
            by_type: dict[str, list[str]] = {}
            for c in reader.connections:
                by_type.setdefault(c.msgtype, [])
                if c.topic not in by_type[c.msgtype]:
                    by_type[c.msgtype].append(c.topic)
            topics = sorted({c.topic for c in reader.connections})
            clouds = sorted(by_type.get(CLOUD_TYPE, []))
            topic = self.opts["topic"]
            if topic is None:
                if len(clouds) != 1:
                    raise DataError(f"{self.bag}: {len(clouds)} PointCloud2 topics ({', '.join(clouds) or 'none'}); "
                                    "name one with topic=TOPIC")
                topic = clouds[0]
            elif topic not in clouds:
                what = "is not a PointCloud2 topic" if topic in topics else "does not exist"
                raise DataError(f"{self.bag}: topic {topic} {what} (PointCloud2 topics: {', '.join(clouds) or 'none'})")
            self.topic = topic
            scan_times, self._logtimes, self.sensor_frame = self._cloud_index(reader, topic)
            self.notes.update(scans=len(scan_times), topic=topic)
            src = self.opts["poses"]
            if src in (None, "tf", "odometry") or src in topics:
                for key in ADDED_OPTIONS:
                    if self.opts[key] != ADDED_OPTIONS[key]:
                        raise ConfigError(f"{self.bag}: {key}= applies to poses=FILE only")
            if src == "odometry":
                from .odometry import OdometryPoses

                self._times, self.unposed_scans = scan_times, 0
                self._odometry = OdometryPoses(self)
                self.notes.update(self._odometry.notes())
                return
            poses, times, keep = self._pose_source(reader, src, by_type, topics, scan_times)
        finally:
            reader.close()
        self._poses, self._times = poses, times
        self._logtimes = self._logtimes[keep]
        self.unposed_scans = len(scan_times) - len(keep)
        self.notes["unposed_scans"] = self.unposed_scans

    def _cloud_index(self, reader, topic: str) -> tuple[np.ndarray, np.ndarray, str]:
        """Header stamps (sorted) and log times of the cloud messages, and the cloud frame: one
        pass over the topic, cached under the lcdbench cache by the bag files' names, sizes and
        mtimes (a rerun reads no cloud to open the bag)."""
        from ..hashing import digest
        from ..storage import atomic_savez, cache_dir

        key = digest({"files": self._file_stats(), "topic": topic, "version": INDEX_VERSION}, 24)
        path = cache_dir() / "rosbag_index" / f"{key}.npz"
        if path.exists():
            try:
                with np.load(path, allow_pickle=False) as z:
                    return z["stamps"], z["logtimes"], str(z["frame"])
            except (OSError, ValueError, KeyError) as e:
                log.warning("%s: unreadable bag index cache entry (%s); rebuilding", path, e)
        stamps, logtimes, frames = [], [], set()
        for _, t, msg in self._messages(reader, [c for c in reader.connections if c.topic == topic]):
            stamps.append(stamp(msg.header))
            logtimes.append(t)
            frames.add(msg.header.frame_id.strip("/"))
        if not stamps:
            raise DataError(f"{self.bag}: topic {topic} holds no messages")
        if len(frames) > 1:
            log.warning("%s: clouds on %s come in several frames (%s); using %s", self.bag, topic,
                        ", ".join(sorted(frames)), sorted(frames)[0])
        order = np.argsort(stamps, kind="stable")
        out = np.asarray(stamps)[order], np.asarray(logtimes, dtype=np.int64)[order], sorted(frames)[0]
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_savez(path, stamps=out[0], logtimes=out[1], frame=np.array(out[2]))
        return out

    def _file_stats(self) -> list[str]:
        return file_stats(_bag_files(self.bag))

    def _pose_source(self, reader, src: str | None, by_type: dict[str, list[str]], topics: list[str],
                     scan_times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tol = self.opts["tolerance"]
        pose_topics = sorted(t for ty in POSE_TYPES for t in by_type.get(ty, []))
        if src is None:
            if len(pose_topics) != 1:
                raise DataError(
                    f"{self.bag}: {'no' if not pose_topics else 'several'} pose topics "
                    f"({', '.join(pose_topics) or 'no nav_msgs/Odometry or geometry_msgs/PoseStamped'}); "
                    "give poses=TOPIC, poses=tf, poses=FILE (TUM) or poses=odometry"
                )
            src = pose_topics[0]
        if src == "tf":
            return self._tf_poses(reader, topics, scan_times, tol)
        if src in pose_topics:
            return self._topic_poses(reader, src, scan_times, tol)
        if src in topics:
            raise DataError(f"{self.bag}: topic {src} is not a pose topic (pose topics: {', '.join(pose_topics) or 'none'})")
        path = Path(src) if Path(src).is_absolute() else self.bag.parent / src
        if not path.exists():
            raise DataError(f"{self.bag}: pose source {src} is neither a topic of the bag nor a file "
                            f"(pose topics: {', '.join(pose_topics) or 'none'})")
        from .pose_frames import to_lidar_frame

        self.pose_file = path
        self.notes["pose_source"] = f"{path.name} (file)"
        traj = P.read_trajectory(path)
        calib = self.opts["calib"]
        self.calib_file = to_lidar_frame(traj, self.bag.parent / calib if calib else None, self.opts["frame"])
        if self.calib_file is not None:
            self.notes["calib"] = str(self.calib_file)
        return P.attach_poses(f"{self.bag} {self.topic}", scan_times, traj, len(scan_times), tol)

    def _read_tf(self, reader) -> TFTree:
        tf = TFTree()
        conns = [c for c in reader.connections if c.topic in TF_TOPICS]
        for conn, _, msg in self._messages(reader, conns):
            for t in msg.transforms:
                tf.add(t, conn.topic == "/tf_static")
        return tf

    def _topic_poses(self, reader, topic: str, scan_times: np.ndarray, tol: float):
        conns = [c for c in reader.connections if c.topic == topic]
        times, mats, bodies = [], [], set()
        for conn, _, msg in self._messages(reader, conns):
            pose = msg.pose.pose if conn.msgtype != "geometry_msgs/msg/PoseStamped" else msg.pose
            times.append(stamp(msg.header))
            mats.append(transform_matrix(pose.position, pose.orientation))
            if conn.msgtype == "nav_msgs/msg/Odometry" and msg.child_frame_id:
                bodies.add(msg.child_frame_id.strip("/"))
        if not times:
            raise DataError(f"{self.bag}: pose topic {topic} holds no messages")
        order = np.argsort(times, kind="stable")
        t_arr, first = np.unique(np.asarray(times)[order], return_index=True)
        traj = P.Trajectory(np.asarray(mats)[order][first], t_arr, "topic")
        self.notes["pose_source"] = f"{topic} (topic)"
        body = next(iter(bodies)) if len(bodies) == 1 else None
        if body and body != self.sensor_frame and any(t in (c.topic for c in reader.connections) for t in TF_TOPICS):
            extr = self._read_tf(reader).static_between(body, self.sensor_frame)
            if extr is not None:
                traj.poses = traj.poses @ extr
                self.notes["extrinsic"] = f"{body} -> {self.sensor_frame} from /tf_static"
        if "extrinsic" not in self.notes and body and body != self.sensor_frame:
            log.warning("%s: poses of %s are taken as poses of the sensor frame %s (no static transform found)",
                        self.bag, body, self.sensor_frame)
        return P.attach_poses(f"{self.bag} {self.topic}", scan_times, traj, len(scan_times), tol)

    def _tf_poses(self, reader, topics: list[str], scan_times: np.ndarray, tol: float):
        if not any(t in topics for t in TF_TOPICS):
            raise DataError(f"{self.bag}: poses=tf but the bag has no /tf or /tf_static topic")
        tf = self._read_tf(reader)
        chain = tf.chain(self.sensor_frame)
        world = (self.opts["world_frame"] or chain[-1]).strip("/")
        if len(chain) == 1 or world not in chain:
            raise DataError(f"{self.bag}: /tf has no transform from {world} to the cloud frame {self.sensor_frame} "
                            f"(frames above it: {' <- '.join(chain)})")
        links = chain[: chain.index(world)]
        if all(f in tf.static for f in links):
            raise DataError(f"{self.bag}: /tf has only static transforms from {world} to the cloud frame "
                            f"{self.sensor_frame} (no motion; frames above it: {' <- '.join(chain)})")
        t_root_s, ok_s = tf.from_root(self.sensor_frame, scan_times, tol)
        t_root_w, ok_w = tf.from_root(world, scan_times, tol)
        keep = np.nonzero(ok_s & ok_w)[0]
        n = len(scan_times)
        if len(keep) < max(2, P.MIN_COVERAGE * n):
            raise DataError(f"{self.bag}: /tf does not cover the scans: {len(keep)} of {n} scans have a "
                            f"{world} -> {self.sensor_frame} transform within {tol:g} s")
        if len(keep) < n:
            log.warning("%s: %d of %d scans have no /tf pose within %g s and are dropped", self.bag, n - len(keep), n, tol)
        self.notes["pose_source"] = f"/tf {world} -> {self.sensor_frame}"
        poses = np.linalg.inv(t_root_w[keep]) @ t_root_s[keep]
        return poses, scan_times[keep], keep

    # -- the Sequence interface ----------------------------------------------------------------
    def read_points(self, i: int) -> tuple[np.ndarray, int]:
        t = int(self._logtimes[i])
        with self._lock:
            if self._reader is None:
                self._reader = self._open()
                self._reader_conns = [c for c in self._reader.connections if c.topic == self.topic]
            msg = None
            for _, _, m in self._messages(self._reader, self._reader_conns, start=t, stop=t + 1):
                if abs(stamp(m.header) - self._times[i]) < 1e-9 or msg is None:
                    msg = m
        if msg is None:
            raise DataError(f"{self.bag}: scan {i} of {self.topic} (log time {t}) could not be read again")
        return cloud_points(msg, self.scan_name(i))

    def scan_name(self, i: int) -> str:
        return f"{self.bag} {self.topic} scan {i}"

    def identity_chunks(self) -> Iterable[bytes]:
        yield options_key(self.opts, ADDED_OPTIONS)
        yield ";".join(self._file_stats()).encode()
        for p in (self.pose_file, self.calib_file):
            if p is not None:
                yield p.read_bytes()

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_reader"] = None
        state.pop("_reader_conns", None)
        state["_lock"] = None
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()


def _is_bag(p: Path) -> bool:
    return (p.is_file() and p.suffix == ".bag") or (p.is_dir() and (p / "metadata.yaml").is_file())


class RosbagDataset(RecordingDataset):
    """ROS 1 / ROS 2 bags (`--dataset rosbag:PATH[,KEY=VALUE...]`): one bag, or a folder of bags,
    one sequence a bag."""

    name = "rosbag"
    spec_options = ROSBAG_OPTIONS
    param_docs = {
        "topic": "the sensor_msgs/PointCloud2 topic (default: the only one in the bag)",
        "poses": "a pose topic (Odometry, PoseStamped, PoseWithCovarianceStamped), 'tf', a TUM/KITTI file, or 'odometry'",
        "world_frame": "with poses=tf: the frame the /tf chain starts from (default: the tree's root)",
        "tolerance": "seconds within which a pose is paired with a scan's header stamp",
        "calib": "with a KITTI poses file: a calib.txt whose Tr turns camera poses into LiDAR poses",
        "frame": "with a KITTI poses file: auto, camera or lidar (as for folder:)",
    }

    def __init__(self, arg: str | None = None) -> None:
        super().__init__(arg)
        self.path, self.opts = split_spec("rosbag", arg, ROSBAG_OPTIONS)
        if not self.path.exists():
            raise DataError(f"{self.path}: no such bag or folder")

    def members(self) -> dict[str, Path]:
        if _is_bag(self.path):
            return {self.path.stem if self.path.is_file() else Path(os.path.abspath(self.path)).name: self.path}
        bags = {(p.stem if p.is_file() else p.name): p for p in sorted(self.path.iterdir()) if _is_bag(p)}
        if not bags:
            raise DataError(f"{self.path}: not a ROS 1 .bag, a ROS 2 bag folder (metadata.yaml) or a folder of bags")
        return bags

    def describe(self) -> str:
        return f"rosbag dataset {self.path}"

    def open_member(self, path: Path, sequence: str) -> BagSequence:
        return BagSequence(path, sequence, self.opts)
