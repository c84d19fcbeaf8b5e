"""Images from numpy: tags found on this side (detect), frames stepped and goal images
taught through the service. The tag is drawn here from its code, not by the project's
renderer: tag36h11 codes 0 and 1 and the place of each of their 36 bits are the AprilTag
standard's (AprilRobotics apriltag, tag36h11.c)."""

import numpy as np
import pytest

import servo_client

# Bit i of a code (most significant first) is module (BIT_X[i], BIT_Y[i]) of the 8 x 8 grid
# whose outer ring is the black border; a 1 is white.
BIT_X = [1, 2, 3, 4, 5, 2, 3, 4, 3, 6, 6, 6, 6, 6, 5, 5, 5, 4, 6, 5, 4, 3, 2, 5, 4, 3, 4, 1,
         1, 1, 1, 1, 2, 2, 2, 3]
BIT_Y = [1, 1, 1, 1, 1, 2, 2, 2, 3, 1, 2, 3, 4, 5, 2, 3, 4, 3, 6, 6, 6, 6, 6, 5, 5, 5, 4, 6,
         5, 4, 3, 2, 5, 4, 3, 4]
CODES = {0: 0x0000000D7E00984B, 1: 0x0000000DDA664CA7}

MODULE = 12  # px
FX = 600.0
SIZE = 0.1  # m, the black square's side
WHITE, BLACK, GREY = 230, 20, 128


def grid(id):
    """The tag's 10 x 10 modules, the white ring included: True where white."""
    g = np.ones((10, 10), bool)
    g[1:9, 1:9] = False
    for i, (x, y) in enumerate(zip(BIT_X, BIT_Y)):
        g[1 + y, 1 + x] = bool(CODES[id] >> (35 - i) & 1)
    return g


def draw(image, id, left, top):
    """Tag `id` with its black square's first pixel at column `left`, row `top`; the
    square's outer corners (pixel centres at integers), TL, TR, BR, BL."""
    modules = np.where(grid(id), WHITE, BLACK).astype(np.uint8)
    tag = np.kron(modules, np.ones((MODULE, MODULE), np.uint8))
    image[top - MODULE:top + 9 * MODULE, left - MODULE:left + 9 * MODULE] = tag
    side = 8 * MODULE
    l, t = left - 0.5, top - 0.5
    return np.array([[l, t], [l + side, t], [l + side, t + side], [l, t + side]])


def frame(*tags):
    image = np.full((480, 640), GREY, np.uint8)
    corners = {id: draw(image, id, left, top) for id, left, top in tags}
    return image, corners


def test_detect_finds_the_tag_where_it_was_drawn():
    image, corners = frame((0, 272, 192), (1, 60, 60))
    found = {d.id: d for d in servo_client.detect(image)}
    assert set(found) == {0, 1}
    for id, expected in corners.items():
        assert found[id].corners.shape == (4, 2)
        np.testing.assert_allclose(found[id].corners, expected, atol=0.3)
        np.testing.assert_allclose(found[id].centre, expected.mean(0), atol=0.3)
        assert found[id].hamming == 0
    # RGB, and a view that is not contiguous, give the same corners.
    rgb = np.repeat(image[:, :, None], 3, axis=2)
    strided = np.repeat(image, 2, axis=1)[:, ::2]
    assert not strided.flags["C_CONTIGUOUS"]
    for same in (rgb, strided):
        again = {d.id: d.corners for d in servo_client.detect(same)}
        assert set(again) == {0, 1}
        for id in again:
            np.testing.assert_array_equal(again[id], found[id].corners)


def test_detect_refuses_what_is_not_an_image():
    with pytest.raises(servo_client.InvalidArgument, match="shape"):
        servo_client.detect(np.zeros((4, 4, 4), np.uint8))
    with pytest.raises(servo_client.InvalidArgument, match="family"):
        servo_client.detect(np.zeros((4, 4), np.uint8), family="16h5")
    with pytest.raises(TypeError):
        servo_client.detect(np.zeros((4, 4), np.float64))


def tag_session(id, tags=(0,)):
    return {"id": id, "camera": {"fx": FX, "fy": FX, "cx": 319.5, "cy": 239.5}, "points": 4 * len(tags),
            "features": {"kind": "apriltag", "tags": [{"id": t, "size": SIZE} for t in tags]}}


def test_a_frame_steps_its_session(client, session_id):
    client.create(tag_session(session_id))
    client.set_setpoint(session_id, tags=[{"id": 0, "distance": 0.5}])
    image, corners = frame((0, 272, 192))
    r = client.step_image(session_id, image, stamp_ns=123)
    assert r.status == "tracking"
    assert r.visible_points == 4
    [d] = r.detections
    assert d.id == 0
    np.testing.assert_allclose(d.corners, corners[0], atol=0.3)
    # The tag's pose gave the depths: 0.1 m over 96 px at 600 px focal length.
    np.testing.assert_allclose(r.depths, FX * SIZE / (8 * MODULE), rtol=0.02)
    # The twist brings the tag (at 0.625 m) nearer, to 0.5 m: forward along z.
    assert r.twist[2] > 0


def test_a_goal_image_teaches_the_set_point(client, session_id):
    client.create(tag_session(session_id))
    image, corners = frame((0, 300, 150))
    taught = client.teach(session_id, image)
    np.testing.assert_allclose(np.array(taught["points"]), corners[0], atol=0.3)
    assert client.state(session_id)["setpoint"] == taught["points"]

    client.configure(session_id, tag_session(session_id, tags=(0, 1)))
    with pytest.raises(servo_client.Rejected, match="1") as e:
        client.teach(session_id, image)
    assert e.value.code == "invalid_input"
    with pytest.raises(servo_client.InvalidArgument):
        client.teach(session_id, np.zeros((2, 2, 2), np.uint8))
