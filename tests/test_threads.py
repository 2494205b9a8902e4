"""landmarks.threads.map_in_threads: the calls' results in their order, as if run one by one."""

import threading
import time

import numpy as np
import pytest

from landmarks.threads import map_in_threads


def test_results_come_in_the_order_of_the_arguments_whatever_the_start_order():
    def slow_square(x: int, pause: float) -> int:
        time.sleep(pause)
        return x * x

    arguments = [(i, 0.01 * (i % 3)) for i in range(12)]
    assert map_in_threads(slow_square, arguments) == [i * i for i in range(12)]
    assert map_in_threads(slow_square, arguments, first=list(range(11, -1, -1))) == [i * i for i in range(12)]
    assert map_in_threads(slow_square, []) == []


def test_the_calling_thread_takes_part_and_one_call_runs_there_alone():
    seen: list[str] = []

    def record(_: int) -> None:
        seen.append(threading.current_thread().name)
        time.sleep(0.02)

    map_in_threads(record, [(0,)])
    assert seen == [threading.current_thread().name]
    seen.clear()
    map_in_threads(record, [(i,) for i in range(8)])
    assert threading.current_thread().name in seen and len(set(seen)) == 2


def test_an_exception_of_a_call_is_raised_to_the_caller():
    def fail_on_three(x: int) -> int:
        if x == 3:
            raise ValueError("three")
        return x

    with pytest.raises(ValueError, match="three"):
        map_in_threads(fail_on_three, [(i,) for i in range(6)])


def test_a_call_inside_a_call_runs_without_waiting_for_itself():
    # the helper thread running an outer call must not queue the inner calls behind itself
    def inner(x: int) -> int:
        time.sleep(0.005)
        return x + 1

    def outer(x: int) -> list[int]:
        return map_in_threads(inner, [(x,), (x + 10,), (x + 20,)])

    done: list[list[list[int]]] = []

    def run() -> None:
        done.append(map_in_threads(outer, [(i,) for i in range(6)]))

    worker = threading.Thread(target=run, daemon=True)
    worker.start()
    worker.join(timeout=30)
    assert not worker.is_alive(), "nested map_in_threads deadlocked"
    assert done == [[[i + 1, i + 11, i + 21] for i in range(6)]]


def test_threaded_verification_equals_one_by_one():
    # the verification's compiled RANSAC seeds its generator per call: threads do not change it
    from landmarks import verify_match

    rng = np.random.default_rng(0)
    image = cv2_blur(rng.random((200, 200)).astype(np.float32) * 255)
    patch = image[60:120, 70:130].copy()
    starts = [np.array([[1.0, 0.0, 70.0 + dx], [0.0, 1.0, 60.0 + dy], [0.0, 0.0, 1.0]])
              for dx, dy in rng.uniform(-3, 3, size=(16, 2))]  # fmt: skip
    alone = [verify_match(patch, image, G) for G in starts]
    threaded = map_in_threads(verify_match, [(patch, image, G) for G in starts])
    assert sum(r.verified for r in alone) >= 12
    for a, b in zip(alone, threaded, strict=True):
        assert a.verified == b.verified and a.num_points == b.num_points
        np.testing.assert_array_equal(a.homography, b.homography)


def cv2_blur(image: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.GaussianBlur(image, (0, 0), 1.5)
