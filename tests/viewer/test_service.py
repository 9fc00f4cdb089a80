"""When a view run with ``--exit-on-finish`` is over, on an injected clock."""

from __future__ import annotations

from viewer.service import Ending


def test_the_view_ends_a_grace_after_the_finish():
    e = Ending(grace_s=1.0, trainer_wait_s=10.0)
    assert not e.over(0.0, finished=False, trainer=False, got=0)
    assert not e.over(5.0, finished=True, trainer=False, got=0)
    assert not e.over(5.9, finished=True, trainer=False, got=0)
    assert not e.over(6.0, finished=True, trainer=False, got=3)  # a poll still bringing rows
    assert e.over(6.0, finished=True, trainer=False, got=0)


def test_a_stopping_trainer_is_waited_for_its_final_weights():
    # The trainer publishes its last weights as it stops, after the market's finish (the
    # view once left first under load and the final version was missing).
    e = Ending(grace_s=1.0, trainer_wait_s=10.0)
    for t in (0.0, 1.0, 3.0, 6.0):
        assert not e.over(t, finished=True, trainer=True, got=0)
    assert not e.over(6.5, finished=True, trainer=False, got=1)  # its token gone
    assert not e.over(7.4, finished=True, trainer=False, got=0)
    assert e.over(7.5, finished=True, trainer=False, got=0)  # a grace after it went


def test_a_trainer_that_serves_on_is_not_waited_for_past_its_limit():
    e = Ending(grace_s=1.0, trainer_wait_s=10.0)
    assert not e.over(0.0, finished=True, trainer=True, got=0)
    assert not e.over(9.9, finished=True, trainer=True, got=0)
    assert not e.over(10.0, finished=True, trainer=True, got=0)
    assert e.over(11.0, finished=True, trainer=True, got=0)


def test_a_new_epoch_starts_the_wait_again():
    e = Ending(grace_s=1.0, trainer_wait_s=10.0)
    assert not e.over(0.0, finished=True, trainer=False, got=0)
    assert not e.over(0.5, finished=False, trainer=False, got=0)  # the market runs again
    assert not e.over(2.0, finished=True, trainer=False, got=0)
    assert e.over(3.0, finished=True, trainer=False, got=0)
