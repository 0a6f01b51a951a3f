"""``--memory`` keeps the evidence it has, by its strength (docs/mapper.md, "Memory"): an
obstacle seen is kept until a scan measures its cell free or occupied; a free cell is kept; a
probably-free cell (a no-echo ray's) is never remembered and erases nothing. And the issue's
figure: an emulated UG01 spinning in its room with code 6 on 0.5 % of its steps leaves no more
free and probably-free cells beyond the walls with memory than without, and the blind sector
keeps its walls."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from common.grid_age import OBSERVED, UNKNOWN_AGE
from common.pose import Pose
from mapper_service.grid import GridSpec
from mapper_service.memory import Memory
from tests.support.spinning_room import SpinningRoom, run, still_room

SPEC = GridSpec(width=40, height=40, resolution=0.1)
V = SPEC.values
T0 = 1_765_000_000 * 10**9
NONE = (np.zeros(0), np.zeros(0))
CELL = 20 * 40 + 25  # column 25, row 20: (0.55, 0.05) m in the grid frame
AT = (np.array([0.55]), np.array([0.05]))


def grid(**cells: int) -> npt.NDArray[np.int8]:
    """A blank grid with ``cells`` (name: value) at CELL and its neighbours east."""
    data = np.full(SPEC.size, V.unknown, np.int8)
    for i, value in enumerate(cells.values()):
        data[CELL + i] = value
    return data


def at(seconds: float) -> int:
    return T0 + round(seconds * 1e9)


def test_probably_free_never_erases_a_remembered_obstacle() -> None:
    mem = Memory(SPEC, 2.0)
    mem.apply(grid(c=V.occupied), Pose(), at(0.0), AT)  # seen: a hit
    # a no-echo ray crosses it (code 6 on the wall): the obstacle stays, and shows
    out = mem.apply(grid(c=V.probably_free), Pose(), at(0.3), NONE)
    assert out.data[CELL] == V.occupied and out.age[CELL] == 30
    assert mem.points == 1
    out = mem.apply(grid(), Pose(), at(0.6), NONE)  # behind the scanner: still held
    assert out.data[CELL] == V.occupied and out.age[CELL] == 60
    # a beam that ended on a hit further on crosses it: strong evidence, the obstacle goes
    out = mem.apply(grid(c=V.free), Pose(), at(0.9), NONE)
    assert out.data[CELL] == V.free and out.age[CELL] == OBSERVED
    assert mem.points == 0
    out = mem.apply(grid(), Pose(), at(1.2), NONE)
    assert out.data[CELL] == V.free and out.age[CELL] == 30  # remembered free, not occupied


def test_a_hit_in_the_cell_renews_the_obstacle_and_memory_forgets_it_in_time() -> None:
    mem = Memory(SPEC, 1.0)
    mem.apply(grid(c=V.occupied), Pose(), at(0.0), AT)
    mem.apply(grid(c=V.occupied), Pose(), at(0.5), AT)  # seen again: one point, renewed
    assert mem.points == 1
    out = mem.apply(grid(c=V.probably_free), Pose(), at(1.4), NONE)
    assert out.data[CELL] == V.occupied and out.age[CELL] == 90
    out = mem.apply(grid(c=V.probably_free), Pose(), at(1.6), NONE)  # 1.1 s old: forgotten
    assert out.data[CELL] == V.probably_free and out.age[CELL] == OBSERVED
    assert mem.points == 0


def test_a_no_echo_ray_is_not_remembered_and_erases_no_free_cell() -> None:
    mem = Memory(SPEC, 2.0)
    mem.apply(grid(a=V.free, b=V.probably_free), Pose(), at(0.0), NONE)
    out = mem.apply(grid(), Pose(), at(0.2), NONE)
    assert out.data[CELL] == V.free and out.age[CELL] == 20  # the free cell is kept
    assert out.data[CELL + 1] == V.unknown and out.age[CELL + 1] == UNKNOWN_AGE  # not this
    assert out.remembered == 1
    # seen probably free now: shown as the scan says, and the free cell it was stays free
    out = mem.apply(grid(a=V.probably_free), Pose(), at(0.4), NONE)
    assert out.data[CELL] == V.probably_free and out.age[CELL] == OBSERVED
    out = mem.apply(grid(), Pose(), at(0.6), NONE)
    assert out.data[CELL] == V.free and out.age[CELL] == 60  # seen free at 0 s, not at 0.4


def test_with_probably_free_set_to_free_the_memory_keeps_both_as_free() -> None:
    spec = GridSpec(width=40, height=40, resolution=0.1, values=type(V)(probably_free=V.free))
    mem = Memory(spec, 2.0)
    data = np.full(spec.size, V.unknown, np.int8)
    data[CELL] = spec.values.probably_free
    mem.apply(data, Pose(), at(0.0), NONE)
    out = mem.apply(np.full(spec.size, V.unknown, np.int8), Pose(), at(0.1), NONE)
    assert out.data[CELL] == V.free and out.age[CELL] == 10


def test_spinning_with_code_6_memory_piles_up_no_rays_and_holds_the_blind_sectors_walls() -> None:
    """The issue's done-when: ``--memory 3``, spinning at 1 rad/s in the emulator's room, 0.5 %
    of steps reading code 6 (with the dark panel's and the grazing walls' own): the share of
    free and probably-free cells beyond a surface stays within 0.5 percentage points of the
    same mapper's without memory (no more than it), and >= 90 % of the surface seen in the
    memory window that lies in the blind sector is shown occupied, in every grid."""
    room = SpinningRoom(still_room(dropout=0.005), GridSpec(), rate=1.0, seed=33)
    plain, kept = run(room, memory=3.0, scans=100, warm=35)  # after 3.5 s: the memory full
    assert plain.beyond_pct > 1.0  # the figure counts something: code 6 rays through walls
    assert kept.beyond_pct <= plain.beyond_pct + 0.5, (kept.beyond_pct, plain.beyond_pct)
    assert min(kept.blind_seen) > 200  # a blind sector with walls in it, in every grid
    assert min(kept.held) >= 0.9, sorted(kept.held)[:5]
    assert kept.held_share >= 0.95
