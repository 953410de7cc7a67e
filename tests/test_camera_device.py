"""OpenCVCamera on a video file (MJPG in .avi, written here) with a synthetic OpenCV YAML
calibration: the calibration read, the frames in order and none twice, the raw pixels
undistorted to the pinhole's, bad calibrations and sources refused by name."""

import cv2
import numpy as np
import pytest
from conftest import wait_until

from hvfc_viewer.rig.camera_device import OpenCVCamera, load_calibration
from hvfc_viewer.rig.device import CameraDevice, DeviceError, DeviceLostError

WIDTH, HEIGHT = 160, 120
K = np.array([[150.0, 0.0, 79.5], [0.0, 150.0, 59.5], [0.0, 0.0, 1.0]])
DIST = np.array([[-0.25, 0.08, 0.001, -0.0005, 0.0]])
RVEC = np.array([[0.1], [-0.2], [0.3]])
TVEC = np.array([[0.05], [-0.1], [1.2]])


def write_calibration(path, skip=(), **override):
    entries = {"camera_matrix": K, "distortion_coefficients": DIST, "rotation": RVEC,
               "translation": TVEC, "image_width": WIDTH, "image_height": HEIGHT, **override}
    storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for key, value in entries.items():
        if key not in skip:
            storage.write(key, value)
    storage.release()
    return path


def write_video(path, frames=5, size=(WIDTH, HEIGHT)):
    """`frames` frames, frame i a white square whose left edge is at x = 10 + 20 i."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, size)
    for i in range(frames):
        image = np.zeros((size[1], size[0], 3), np.uint8)
        image[40:70, 10 + 20 * i:40 + 20 * i] = 255
        writer.write(image)
    writer.release()
    return path


def square_left_edge(image) -> int:
    columns = image.mean(axis=(0, 2))
    return int(np.flatnonzero(columns > 60)[0])


def test_the_calibration_is_read(tmp_path):
    cal = load_calibration(write_calibration(tmp_path / "camera.yaml"))
    assert np.allclose(cal.K, K) and np.allclose(cal.dist, DIST.ravel())
    assert np.allclose(cal.cRb, cv2.Rodrigues(RVEC)[0]) and np.allclose(cal.ctb, TVEC.ravel())
    assert (cal.width, cal.height) == (WIDTH, HEIGHT)
    matrix = write_calibration(tmp_path / "matrix.yaml", rotation=cv2.Rodrigues(RVEC)[0])
    assert np.allclose(load_calibration(matrix).cRb, cal.cRb)


@pytest.mark.parametrize(("skip", "override", "message"), [
    (("translation",), {}, "'translation' is missing"),
    (("camera_matrix",), {}, "'camera_matrix' is missing"),
    ((), {"distortion_coefficients": np.zeros((1, 3))}, "has 3 values"),
    ((), {"rotation": np.eye(3) * 2.0}, "rotation matrix"),
    ((), {"camera_matrix": np.eye(2)}, "3x3 K"),
])
def test_a_bad_calibration_is_refused_by_key(tmp_path, skip, override, message):
    path = write_calibration(tmp_path / "camera.yaml", skip=skip, **override)
    with pytest.raises(ValueError, match=message):
        load_calibration(path)


def test_the_frames_in_order_each_once(tmp_path):
    video = write_video(tmp_path / "frames.avi")
    with OpenCVCamera(video, calibration=write_calibration(tmp_path / "camera.yaml")) as cam:
        assert isinstance(cam, CameraDevice)
        frames = []

        def all_read():
            got = cam.read()
            if got is not None:
                frames.append(got)
            return cam.finished and got is None and cam.read() is None

        wait_until(all_read, timeout=10, what="the video's 5 frames")
    assert cam.frames == 5
    edges = [square_left_edge(image) for _, image in frames]
    # a 10 fps file paced at its rate, read at 50 Hz: every frame, in order
    assert edges == [10, 30, 50, 70, 90]
    assert all(image.shape == (HEIGHT, WIDTH, 3) for _, image in frames)
    times = [t for t, _ in frames]
    assert np.all(np.diff(times) > 0)


def test_raw_pixels_are_undistorted_to_the_pinhole(tmp_path):
    video = write_video(tmp_path / "frames.avi", frames=1)
    with OpenCVCamera(video, calibration=write_calibration(tmp_path / "camera.yaml")) as cam:
        pinhole = np.array([[79.5, 59.5], [10.0, 10.0], [150.0, 20.0], [30.0, 110.0]])
        rays = np.linalg.solve(K, np.c_[pinhole, np.ones(4)].T).T
        raw = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K, DIST)[0].reshape(-1, 2)
        assert np.abs(raw - pinhole).max() > 3.0  # the distortion moves the corners
        assert np.allclose(cam.undistort_pixels(raw), pinhole, atol=0.01)
        assert np.allclose(cam.undistort_pixels(raw[1]), pinhole[1], atol=0.01)


def test_a_frame_of_another_size_or_no_source_is_refused(tmp_path):
    calibration = write_calibration(tmp_path / "camera.yaml")
    video = write_video(tmp_path / "big.avi", frames=2, size=(320, 240))
    with OpenCVCamera(video, calibration=calibration) as cam:
        with pytest.raises(DeviceError, match="320x240 frames, the calibration is for 160x120"):
            wait_until(lambda: cam.read(), timeout=5, what="the size error")
    with pytest.raises(DeviceLostError, match="cannot open"):
        OpenCVCamera(tmp_path / "missing.avi", calibration=calibration)
