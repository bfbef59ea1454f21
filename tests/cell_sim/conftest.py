"""The cell tests need pybullet (the sim extra), which ships wheels for CPython 3.10 and 3.11 only: elsewhere
the whole package is skipped with that reason. One trained skill (five scripted demonstrations, trained and
planned in-process by InProcessLink) is shared by the cell tests."""

import pytest

pytest.importorskip(
    "pybullet", reason="the PyBullet cell needs robocell[sim]: pybullet 3.2.7 has wheels for Python 3.10/3.11 only"
)


@pytest.fixture(scope="session")
def demos():
    from robocell.cell_sim.demonstrator import scripted_demonstrations
    from robocell.cell_sim.scenario import Scenario

    return scripted_demonstrations(Scenario())


@pytest.fixture(scope="session")
def link(demos):
    """The services' training and planning in this process, trained on the scripted demos."""
    from robocell.cell_sim.story import SKILL_DURATION, InProcessLink, demonstration_message
    from robocell.schemas import TrainRequest

    link = InProcessLink()
    for demo in demos:
        link.put_demo(demonstration_message(demo))
    link.train(TrainRequest(skill="bin_picking", duration=SKILL_DURATION))
    return link


@pytest.fixture(scope="session")
def planner(link):
    from robocell.cell_sim.story import link_planner

    return link_planner(link)
