"""mv6d calibrate: camera poses from ChArUco views, checked against views rendered at KNOWN poses.

The reference renderer is independent of mv6d.calib.charuco: it maps the board plane into the
image with the homography ``H = K [r1 r2 t] A`` (``A``: texture pixel -> board metres, from the
pixel mapping documented by ``board_image``, itself checked against OpenCV's detector below),
supersampled 3x and area-averaged, then blurred and noised.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from mv6d.calib import (
    BoardSpec,
    board_image,
    board_pose,
    calibrate_moving_camera,
    calibrate_rig,
    check_calibration_matches,
    load_calibration,
    save_calibration,
)
from mv6d.calib.board import board_corners_m, make_board
from mv6d.calib.charuco import mean_rotation
from mv6d.cli.calibrate import calibrate
from mv6d.geometry.camera import Intrinsics
from mv6d.geometry.se3 import invert_transform, make_transform, rotation_angle_rad, rotvec_to_matrix

SPEC = BoardSpec()  # 7x5, 40 mm squares, 30 mm markers, DICT_5X5_100
PX_PER_M = 2500.0  # 100 px per square: the texture's scale is exact
MARGIN_M = 0.01
TEXTURE = board_image(SPEC, PX_PER_M, MARGIN_M)
CENTRE = np.array([0.14, 0.10, 0.0])  # board centre, board frame
TOL_MM, TOL_DEG = 2.0, 0.2

INTRINSICS = {
    "101": Intrinsics(612.0, 610.0, 322.0, 238.0, 640, 480),
    "202": Intrinsics(600.0, 600.0, 319.5, 239.5, 640, 480),
    "303": Intrinsics(640.0, 641.0, 316.0, 243.0, 640, 480),
}


def look_from(eye: np.ndarray, target: np.ndarray, roll_deg: float = 0.0) -> np.ndarray:
    """``(4, 4)`` T_board_cam of a camera at ``eye`` looking at ``target`` (board frame)."""
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z], axis=1) @ rotvec_to_matrix(np.array([0.0, 0.0, np.radians(roll_deg)]))
    return make_transform(R, eye)


def eye_at(dist_m: float, tilt_deg: float, azimuth_deg: float) -> np.ndarray:
    """A point ``dist_m`` from the board centre, ``tilt_deg`` off the board normal, in front of it."""
    t, a = np.radians(tilt_deg), np.radians(azimuth_deg)
    return CENTRE + dist_m * np.array([np.sin(t) * np.cos(a), np.sin(t) * np.sin(a), -np.cos(t)])


def render(T_cam_board: np.ndarray, intr: Intrinsics, rng: np.random.Generator, f: int = 3) -> np.ndarray:
    """``(H, W)`` uint8 view of the board by a camera at ``T_cam_board`` (grey background)."""
    K = intr.K.copy()
    K[:2] *= f
    K[:2, 2] += (f - 1) / 2  # pixel centres at integers in both resolutions
    m = MARGIN_M * PX_PER_M
    A = np.array([[1 / PX_PER_M, 0, (0.5 - m) / PX_PER_M], [0, 1 / PX_PER_M, (0.5 - m) / PX_PER_M], [0, 0, 1]])
    H = K @ np.column_stack([T_cam_board[:3, 0], T_cam_board[:3, 1], T_cam_board[:3, 3]]) @ A
    hi = cv2.warpPerspective(TEXTURE, H, (intr.width * f, intr.height * f), flags=cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_CONSTANT, borderValue=110)  # fmt: skip
    img = cv2.resize(hi, (intr.width, intr.height), interpolation=cv2.INTER_AREA).astype(np.float32)
    img = cv2.GaussianBlur(img, (0, 0), 0.7) + rng.normal(0.0, 2.0, img.shape)
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)


def blank(intr: Intrinsics, rng: np.random.Generator) -> np.ndarray:
    return np.clip(110 + rng.normal(0, 2.0, intr.shape), 0, 255).astype(np.uint8)


# Three fixed cameras 0.55-0.65 m from the board, 25-40 degrees off its normal, rolled.
TRUTH = {
    "101": look_from(eye_at(0.60, 30, 180), CENTRE + [0.01, -0.01, 0], 0.0),
    "202": look_from(eye_at(0.60, 35, 60), CENTRE + [-0.02, 0.01, 0], 10.0),
    "303": look_from(eye_at(0.65, 40, -60), CENTRE + [0.02, 0.02, 0], -10.0),
}
"""T_board_cam of each camera."""


def pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(translation error mm, rotation error deg)."""
    dt = 1000.0 * float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]))
    return dt, float(np.degrees(rotation_angle_rad(T_est[:3, :3], T_true[:3, :3])))


@pytest.fixture(scope="module")
def rig_captures() -> dict[str, list[np.ndarray]]:
    rng = np.random.default_rng(7)
    return {s: [render(invert_transform(T), INTRINSICS[s], rng) for _ in range(4)] for s, T in TRUTH.items()}


def assert_rig_recovered(calib, T_world_board: np.ndarray) -> list[tuple[float, float]]:
    errors = []
    for s, T_board_cam in TRUTH.items():
        errors.append(pose_error(calib.cameras[s].T_world_cam, T_world_board @ T_board_cam))
    serials = list(TRUTH)
    for i, a in enumerate(serials):
        for b in serials[i + 1 :]:
            rel_true = invert_transform(TRUTH[a]) @ TRUTH[b]
            rel_est = invert_transform(calib.cameras[a].T_world_cam) @ calib.cameras[b].T_world_cam
            errors.append(pose_error(rel_est, rel_true))
    worst = np.max(errors, axis=0)
    print(f"max error (absolute and camera-to-camera): {worst[0]:.3f} mm, {worst[1]:.4f} deg")
    assert worst[0] < TOL_MM and worst[1] < TOL_DEG, errors
    return errors


def test_board_image_puts_corners_where_documented():
    """OpenCV finds the corners of the printed board at ``x * px_per_m + margin - 0.5``."""
    img = board_image(SPEC, PX_PER_M, MARGIN_M)
    assert img.shape == (550, 750) and img.dtype == np.uint8
    corners, ids, _, _ = cv2.aruco.CharucoDetector(make_board(SPEC)).detectBoard(img)
    assert len(ids) == SPEC.n_corners
    expected = board_corners_m(SPEC)[ids.ravel(), :2] * PX_PER_M + MARGIN_M * PX_PER_M - 0.5
    np.testing.assert_allclose(corners.reshape(-1, 2), expected, atol=0.05)
    np.testing.assert_allclose(board_corners_m(SPEC), make_board(SPEC).getChessboardCorners(), atol=1e-6)


def test_board_spec_refuses_bad_fields():
    with pytest.raises(ValueError, match="marker_m"):
        BoardSpec(marker_m=0.05)
    with pytest.raises(ValueError, match="dictionary 'DICT_9X9'"):
        BoardSpec(dictionary="DICT_9X9")
    with pytest.raises(ValueError, match="needs 60 markers"):
        BoardSpec(squares_x=12, squares_y=10, dictionary="DICT_4X4_50")


def test_mean_rotation_of_symmetric_pair_is_the_middle():
    R0 = rotvec_to_matrix(np.array([0.1, -0.2, 0.3]))
    w = np.array([0.0, 0.0, np.radians(3.0)])
    R = np.stack([R0 @ rotvec_to_matrix(w), R0 @ rotvec_to_matrix(-w)])
    assert np.degrees(rotation_angle_rad(mean_rotation(R), R0)) < 1e-9


def test_rig_of_three_cameras_recovered(rig_captures):
    calib = calibrate_rig(rig_captures, INTRINSICS, SPEC)
    assert calib.world == "board" and list(calib.cameras) == list(TRUTH)
    assert_rig_recovered(calib, np.eye(4))
    for cam in calib.cameras.values():
        assert cam.captures_used == 4 and cam.captures_rejected == 0
        assert 0 < cam.reprojection_rms_px < 0.5


def test_world_frame_of_a_camera(rig_captures):
    calib = calibrate_rig(rig_captures, INTRINSICS, SPEC, world="202")
    np.testing.assert_array_equal(calib.cameras["202"].T_world_cam, np.eye(4))
    assert_rig_recovered(calib, invert_transform(TRUTH["202"]))  # T_world_board = T_202_board
    assert pose_error(calib.T_world_board, invert_transform(TRUTH["202"]))[0] < TOL_MM
    with pytest.raises(ValueError, match="world '999'"):
        calibrate_rig(rig_captures, INTRINSICS, SPEC, world="999")


def test_moved_board_capture_is_rejected(rig_captures):
    rng = np.random.default_rng(3)
    moved = make_transform(rotvec_to_matrix(np.radians([0.0, 0.0, 4.0])), [0.03, 0.01, 0.0])  # T_board_board'
    captures = dict(rig_captures)
    captures["202"] = {f"{i:03d}.png": img for i, img in enumerate(rig_captures["202"])}
    captures["202"]["004.png"] = render(invert_transform(TRUTH["202"]) @ moved, INTRINSICS["202"], rng)
    calib = calibrate_rig(captures, INTRINSICS, SPEC)
    cam = calib.cameras["202"]
    assert (cam.captures_used, cam.captures_rejected) == (4, 1)
    assert cam.rejected[0].startswith("004.png: pose") and "from the median" in cam.rejected[0]
    assert_rig_recovered(calib, np.eye(4))


def test_no_board_in_view_names_the_camera(rig_captures):
    rng = np.random.default_rng(5)
    captures = dict(rig_captures, **{"303": [blank(INTRINSICS["303"], rng) for _ in range(2)]})
    with pytest.raises(ValueError, match=r"camera 303: no ChArUco board \(7x5 squares.*2 capture"):
        calibrate_rig(captures, INTRINSICS, SPEC)
    # one capture without the board among good ones: rejected, not fatal
    captures = dict(rig_captures, **{"303": rig_captures["303"] + [blank(INTRINSICS["303"], rng)]})
    cam = calibrate_rig(captures, INTRINSICS, SPEC).cameras["303"]
    assert cam.rejected == ("#4: no board found",)


def test_wrong_image_size_and_missing_intrinsics_are_named(rig_captures):
    captures = dict(rig_captures, **{"101": [np.zeros((720, 1280), np.uint8)]})
    with pytest.raises(ValueError, match="camera 101, capture #0: image is 1280x720 but the intrinsics are for 640x"):
        calibrate_rig(captures, INTRINSICS, SPEC)
    with pytest.raises(ValueError, match="no intrinsics for camera.* 303"):
        calibrate_rig(rig_captures, {s: INTRINSICS[s] for s in ("101", "202")}, SPEC)


def test_moving_camera_gives_a_pose_per_position(rig_captures):
    intr = INTRINSICS["202"]
    rng = np.random.default_rng(11)
    images = {f"p{i}": rig_captures[s][0] if s == "202" else render(invert_transform(T), intr, rng)
              for i, (s, T) in enumerate(TRUTH.items())}  # fmt: skip
    images["p3"] = blank(intr, rng)
    calib = calibrate_moving_camera(images, intr, SPEC, serial="202")
    assert calib.mode == "moving" and list(calib.cameras) == ["202/p0", "202/p1", "202/p2"]
    assert calib.skipped == ("p3: no board found",)
    errors = [pose_error(calib.cameras[f"202/p{i}"].T_world_cam, T) for i, T in enumerate(TRUTH.values())]
    print(f"moving camera: max error {max(e[0] for e in errors):.3f} mm, {max(e[1] for e in errors):.4f} deg")
    assert max(e[0] for e in errors) < TOL_MM and max(e[1] for e in errors) < TOL_DEG


def test_board_pose_without_board_is_none():
    assert board_pose(blank(INTRINSICS["101"], np.random.default_rng(0)), INTRINSICS["101"], SPEC) is None


def test_calibration_json_round_trip_and_field_errors(rig_captures, tmp_path):
    calib = calibrate_rig(rig_captures, INTRINSICS, SPEC, world="101")
    path = save_calibration(tmp_path / "rig.json", calib)
    back = load_calibration(path)
    assert back.board == calib.board and back.world == "101" and back.mode == "rig"
    assert list(back.cameras) == list(calib.cameras)
    for s, cam in calib.cameras.items():
        got = back.cameras[s]
        assert got.intrinsics == cam.intrinsics
        np.testing.assert_allclose(got.T_world_cam, cam.T_world_cam, rtol=0, atol=1e-15)
        assert (got.reprojection_rms_px, got.captures_used, got.captures_rejected) == (
            cam.reprojection_rms_px, cam.captures_used, cam.captures_rejected)  # fmt: skip
    np.testing.assert_allclose(back.T_world_board, calib.T_world_board, atol=1e-15)

    data = json.loads(path.read_text())
    bad = json.loads(json.dumps(data))
    del bad["cameras"]["202"]["T_world_cam"]
    (tmp_path / "a.json").write_text(json.dumps(bad))
    with pytest.raises(ValueError, match=r"a\.json: cameras\.202\.T_world_cam is missing"):
        load_calibration(tmp_path / "a.json")
    bad = json.loads(json.dumps(data))
    bad["cameras"]["303"]["intrinsics"]["fx"] = -1.0
    (tmp_path / "b.json").write_text(json.dumps(bad))
    with pytest.raises(ValueError, match=r"b\.json: cameras\.303\.intrinsics: Intrinsics\.fx must be > 0"):
        load_calibration(tmp_path / "b.json")
    bad = json.loads(json.dumps(data))
    bad["cameras"]["101"]["T_world_cam"][0][0] = 2.0
    (tmp_path / "c.json").write_text(json.dumps(bad))
    with pytest.raises(ValueError, match=r"c\.json: cameras\.101\.T_world_cam.* not orthonormal"):
        load_calibration(tmp_path / "c.json")
    bad = json.loads(json.dumps(data))
    bad["board"]["square_m"] = 40
    (tmp_path / "d.json").write_text(json.dumps(bad))
    with pytest.raises(ValueError, match=r"d\.json: board: BoardSpec\.square_m is 40.0 m"):
        load_calibration(tmp_path / "d.json")
    bad = json.loads(json.dumps(data))
    del bad["board"]["square_m"]
    (tmp_path / "f.json").write_text(json.dumps(bad))
    with pytest.raises(ValueError, match=r"f\.json: board: field\(s\) square_m missing"):
        load_calibration(tmp_path / "f.json")
    (tmp_path / "e.json").write_text("{")
    with pytest.raises(ValueError, match=r"e\.json is not valid JSON"):
        load_calibration(tmp_path / "e.json")


def test_mismatched_serials_or_resolutions_are_refused(rig_captures):
    calib = calibrate_rig(rig_captures, INTRINSICS, SPEC)
    check_calibration_matches(calib, ["303", "101", "202"], {"101": (640, 480), "202": (640, 480), "303": (640, 480)})
    check_calibration_matches(calib, ["101", "202", "303"], [(640, 480)] * 3)
    missing_and_extra = r"camera\(s\) 404 are not in the calibration.*calibrated camera\(s\) 303 are not connected"
    with pytest.raises(ValueError, match=missing_and_extra):
        check_calibration_matches(calib, ["101", "202", "404"], [(640, 480)] * 3)
    with pytest.raises(ValueError, match="camera 202 streams 1280x720 but was calibrated at 640x480"):
        check_calibration_matches(calib, ["101", "202", "303"], [(640, 480), (1280, 720), (640, 480)])


def _write_capture_folder(root, rig_captures) -> None:
    for s, images in rig_captures.items():
        (root / s).mkdir(parents=True)
        for i, img in enumerate(images):
            cv2.imwrite(str(root / s / f"{i:03d}.png"), cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
        cv2.imwrite(str(root / s / "depth_000.png"), np.zeros(img.shape, np.uint16))  # ignored


def test_cli_end_to_end(rig_captures, tmp_path, capsys):
    images = tmp_path / "captures"
    _write_capture_folder(images, rig_captures)
    intr_file = tmp_path / "intrinsics.json"
    entries = {s: {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy, "width": k.width, "height": k.height}
               for s, k in INTRINSICS.items()}  # fmt: skip
    entries["101"]["dist"] = [0.0, 0.0, 0.0, 0.0, 0.0]
    intr_file.write_text(json.dumps(entries))
    out = tmp_path / "rig.json"
    board_png = tmp_path / "board.png"
    assert calibrate(images=images, intrinsics=intr_file, out=out, print_board=board_png, dpi=100.0) == 0
    printed = capsys.readouterr().out
    assert "camera 202 (640x480): 4 captures used, 0 rejected; reprojection RMS" in printed
    calib = load_calibration(out)
    assert_rig_recovered(calib, np.eye(4))
    assert calib.cameras["101"].dist == (0.0,) * 5
    printable = cv2.imread(str(board_png), cv2.IMREAD_GRAYSCALE)
    ppm = 100.0 / 0.0254
    margin = 2 * round(0.02 * ppm)  # half a square on each side
    assert printable.shape == (round(0.20 * ppm) + margin, round(0.28 * ppm) + margin)
    _, ids, _, _ = cv2.aruco.CharucoDetector(make_board(SPEC)).detectBoard(printable)
    assert len(ids) == SPEC.n_corners

    # bad intrinsics file: one line naming file, camera and field; nothing written
    entries["202"].pop("fy")
    intr_file.write_text(json.dumps(entries))
    out2 = tmp_path / "rig2.json"
    with pytest.raises(SystemExit, match=r"mv6d calibrate: --intrinsics .*intrinsics\.json: 202\.fy is missing"):
        calibrate(images=images, intrinsics=intr_file, out=out2)
    assert not out2.exists()
    two = tmp_path / "two_cameras.json"
    two.write_text(json.dumps({s: entries["101"] for s in ("101", "202")}))
    with pytest.raises(SystemExit, match=r"no intrinsics in .*two_cameras\.json for camera\(s\) 303"):
        calibrate(images=images, intrinsics=two, out=out2)
    assert not out2.exists()
    assert not list(tmp_path.glob(".rig2.json*"))


def test_calibration_from_a_recording_of_the_board(rig_captures, tmp_path, capsys):
    """``--recording``: the captures and the intrinsics come from RealSense recordings of the
    cameras (written with pyrealsense2's software device); the poses as from PNG captures, and
    ``--export-captures`` writes an --images folder that calibrates the same."""
    pytest.importorskip("pyrealsense2", reason="pyrealsense2 (the realsense extra) is not installed")
    from mv6d.live.recording import write_camera_recording

    rec = tmp_path / "rec"
    for serial, frames in rig_captures.items():
        rgb = np.stack([np.repeat(f[..., None], 3, axis=2) for f in frames])
        depth = np.full(rgb.shape[:3], 0.6, np.float32)
        write_camera_recording(rec / f"{serial}.db3", serial, rgb, depth, INTRINSICS[serial])
    out, export = tmp_path / "rig.json", tmp_path / "exported"
    assert calibrate(recording=rec, every=1, out=out, export_captures=export) == 0
    printed = capsys.readouterr().out
    assert "camera 303: 4 captures from" in printed and "4 captures used, 0 rejected" in printed
    calib = load_calibration(out)
    assert_rig_recovered(calib, np.eye(4))
    for serial, k in INTRINSICS.items():  # the stream profiles' intrinsics
        got = calib.cameras[serial].intrinsics
        assert (got.fx, got.fy, got.cx, got.cy, got.width, got.height) == pytest.approx((k.fx, k.fy, k.cx, k.cy, k.width, k.height))
    assert sorted(p.name for p in (export / "101").iterdir()) == ["000.png", "001.png", "002.png", "003.png"]
    again = tmp_path / "again.json"
    assert calibrate(images=export, intrinsics=export / "intrinsics.json", out=again) == 0
    assert_rig_recovered(load_calibration(again), np.eye(4))
    # every second frame, at most one capture: fewer captures, still a pose each
    assert calibrate(recording=rec, every=2, max_captures=1, out=tmp_path / "one.json") == 0
    assert "camera 101: 1 captures from" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="--recording brings its own captures"):
        calibrate(recording=rec, images=export, out=tmp_path / "x.json")
    with pytest.raises(SystemExit, match="--export-captures writes the captures of a --recording"):
        calibrate(images=export, intrinsics=export / "intrinsics.json", export_captures=export, out=tmp_path / "x.json")
    with pytest.raises(SystemExit, match=r"--recording .*empty: recording folder .* holds no recording"):
        (tmp_path / "empty").mkdir()
        calibrate(recording=tmp_path / "empty", out=tmp_path / "x.json")
    assert not (tmp_path / "x.json").exists()


def test_cli_bad_input_exits_2_with_one_line(tmp_path, monkeypatch, capsys):
    from mv6d.cli import main

    (tmp_path / "caps" / "101").mkdir(parents=True)
    cv2.imwrite(str(tmp_path / "caps" / "101" / "0.png"), np.zeros((480, 640), np.uint8))
    (tmp_path / "intr.json").write_text("not json")
    out = tmp_path / "rig.json"
    monkeypatch.setattr("sys.argv", ["mv6d", "calibrate", "--images", str(tmp_path / "caps"),
                                     "--intrinsics", str(tmp_path / "intr.json"), "--out", str(out)])  # fmt: skip
    with pytest.raises(SystemExit) as exc:
        main()
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mv6d calibrate: --intrinsics") and "is not valid JSON" in err and "\n" not in err
    assert not out.exists()
