"""python -m benchmarks.stages: every stage of one frame, in seconds and against SGBM, with
the network passes the engine ran and the tiles it refined."""

from benchmarks import stages

SMALL = ['-p', 'phase1_width:=64', '-p', 'patch_size:=64', '-p', 'patch_overlap:=16',
         '-p', 'phase2_fraction:=0.25']


def test_the_stages_of_one_frame_are_timed_against_sgbm(capsys):
    stages.main(['--size', '160x96', *SMALL])
    out = capsys.readouterr().out
    rows = {r[0]: (float(r[1]), float(r[2])) for r in
            ([c.strip() for c in line.strip('|').split('|')] for line in out.splitlines()
             if line.startswith('| ') and not line.startswith('| stage'))}
    sgbm = rows.pop('SGBM (16 disp), same process')
    assert sgbm[1] == 1.0
    # 96x160 in 64-px patches with 16 px overlap: 2 x 3 tiles; adaptive refines ceil(6/4) = 2.
    assert 'tile passes (network, 2 of 6 tiles)' in rows
    total = rows['engine total'][0]
    assert rows['phase 1'][0] + rows['phase 2'][0] <= total
    assert all(0.0 <= s <= total for s, _ in rows.values())
    for s, ratio in rows.values():  # within the rounding of the printed milliseconds
        assert abs(ratio - s / sgbm[0]) <= 0.01 + 0.0006 / sgbm[0] + 0.0006 * s / sgbm[0] ** 2
    assert 'EPE noc px: SGBM' in out
