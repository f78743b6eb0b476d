"""ActionQueue: the committed actions of each env, executed one at a time, right-aligned in a fixed capacity."""

import numpy as np
import pytest

from sb3_srl.common.action_queue import ActionQueue


def sequences(n_envs, k, dim=2, start=0.0):
    return (start + np.arange(n_envs * k * dim, dtype=np.float32)).reshape(n_envs, k, dim)


def test_an_empty_queue_is_due_everywhere_and_refuses_to_pop():
    queue = ActionQueue.empty(3, 4, (2,))
    assert queue.capacity == 4 and queue.due().tolist() == [0, 1, 2]
    with pytest.raises(RuntimeError, match=r"Envs \[0, 1, 2\] have no action committed"):
        queue.pop()


def test_push_and_pop_execute_each_commitment_in_order_whatever_its_length():
    queue = ActionQueue.empty(2, 4, (2,))
    long, short = sequences(1, 4), sequences(1, 2, start=100.0)
    queue.push([0], long)
    queue.push([1], short)
    popped = [queue.pop() for _ in range(2)]
    np.testing.assert_array_equal(popped[0], [long[0, 0], short[0, 0]])
    np.testing.assert_array_equal(popped[1], [long[0, 1], short[0, 1]])
    np.testing.assert_array_equal(queue.prev_action, popped[1])
    assert queue.remaining.tolist() == [2, 0] and queue.due().tolist() == [1]
    # What is left, next first, zero-padded: env 0 its last two actions, env 1 nothing
    pending = queue.pending()
    np.testing.assert_array_equal(pending[0, :2], long[0, 2:])
    assert not pending[0, 2:].any() and not pending[1].any()
    with pytest.raises(ValueError, match="does not fit a queue of capacity 4"):
        queue.push([1], sequences(1, 5))


def test_next_actions_plans_only_the_due_envs_from_their_previous_actions():
    queue = ActionQueue.empty(2, 2, (1,))
    asked = []

    def plan(envs, prev_action):
        asked.append((envs.tolist(), prev_action.ravel().tolist()))
        return np.ones((len(envs), 2, 1), np.float32) * (len(asked) * 10)

    queue.next_actions(plan)
    queue.executed(np.array([[1.5], [2.5]]), dones=np.array([False, True]))
    assert queue.remaining.tolist() == [1, 0] and queue.prev_action.ravel().tolist() == [1.5, 0.0]
    actions = queue.next_actions(plan)
    assert asked == [([0, 1], [0.0, 0.0]), ([1], [0.0])]
    assert actions.ravel().tolist() == [10.0, 20.0]


def test_hold_repeats_one_action():
    queue = ActionQueue.empty(2, 4, (2,))
    queue.hold(1, np.array([0.5, -0.5], np.float32), 3)
    assert queue.remaining.tolist() == [0, 3]
    np.testing.assert_array_equal(queue.pending()[1], [[0.5, -0.5]] * 3 + [[0.0, 0.0]])


def test_take_executes_several_at_once():
    queue = ActionQueue.empty(1, 3, (2,))
    queue.push([0], sequences(1, 3))
    np.testing.assert_array_equal(queue.take(0, 2), sequences(1, 3)[0, :2])
    assert queue.remaining.tolist() == [1]
    with pytest.raises(RuntimeError, match="has 1 actions committed, 2 were asked for"):
        queue.take(0, 2)


def test_resume_copies_the_callers_state_and_refuses_anything_else():
    queue = ActionQueue.empty(2, 3, (2,))
    queue.push([0, 1], sequences(2, 3))
    resumed = ActionQueue.resume(tuple(queue), 2, 3, (2,))
    resumed.pop()
    assert queue.remaining.tolist() == [3, 3]  # the caller's arrays are untouched
    assert ActionQueue.resume(None, 2, 3, (2,)).due().tolist() == [0, 1]
    with pytest.raises(ValueError, match="must be the state returned by the previous predict"):
        ActionQueue.resume("state", 2, 3, (2,))
    with pytest.raises(ValueError, match=r"expected \[\(1, 3, 2\), \(1,\), \(1, 2\)\] for 1 env"):
        ActionQueue.resume(tuple(queue), 1, 3, (2,))
