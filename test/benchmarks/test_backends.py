"""python -m benchmarks.backends: one row per runtime and phase-2 tile mode, tile
counts as the engine reports them, ratios against SGBM of the same run."""

from benchmarks import backends

SMALL = ['-p', 'phase1_width:=64', '-p', 'patch_size:=64', '-p', 'patch_overlap:=16',
         '-p', 'phase2_fraction:=0.25']


def test_rows_per_runtime_and_tile_mode_with_ratios_to_sgbm(capsys):
    backends.main(['--sizes', '160x96', '--profiles', 'small', 'small_gated', '--runtimes',
                   'torch', 'onnxruntime', '--phase2-tiles', 'all', 'adaptive', *SMALL])
    out = capsys.readouterr().out
    rows = [[c.strip() for c in line.strip('|').split('|')] for line in out.splitlines()
            if line.startswith('| 160x96')]
    sgbm = rows[0]
    assert sgbm[1] == 'sgbm (16 disp)' and sgbm[9] == '1.00'
    learned = {(r[1], r[3], r[5]) for r in rows[1:]}
    # 96x160 in 64-px patches with 16 px overlap: 2 x 3 tiles; adaptive refines ceil(6/4) = 2.
    assert learned == {('orstereo-small', 'cpu', 'all 6/6'),
                       ('orstereo-small', 'cpu', 'adaptive 2/6'),
                       ('orstereo-small_gated', 'cpu', 'all 6/6'),
                       ('orstereo-small_gated', 'cpu', 'adaptive 2/6'),
                       ('orstereo-small', 'CPUExecutionProvider', 'all 6/6'),
                       ('orstereo-small', 'CPUExecutionProvider', 'adaptive 2/6')}
    for r in rows[1:]:  # within the rounding of SGBM's printed milliseconds
        total, ratio, sgbm_s = float(r[8]), float(r[9]), float(sgbm[8])
        assert abs(ratio - total / sgbm_s) <= total * 0.0006 / sgbm_s ** 2 + 0.01
    # The shipped ONNX models are of the shipped (small) weights: small_gated is noted, once.
    notes = [line for line in out.splitlines()
             if line.startswith('- 160x96 small_gated onnxruntime')]
    assert len(notes) == 1 and 'not run' in notes[0]


def test_the_default_runtime_row_says_what_auto_chose_and_the_initializer_alone(capsys):
    backends.main(['--sizes', '160x96', '--profiles', 'small', 'small_gated',
                   '--initializer-width', '64', *SMALL])
    out = capsys.readouterr().out
    rows = [[c.strip() for c in line.strip('|').split('|')] for line in out.splitlines()
            if line.startswith('| 160x96')]
    # small_gated has random weights (no ONNX models); the shipped models are small's
    assert {(r[1], r[3]) for r in rows[1:]} == {
        ('orstereo-small_gated', 'auto: torch (cpu)'),
        ('orstereo-small', 'auto: onnxruntime (CPUExecutionProvider)')}
    assert all(float(r[11]) >= 0 for r in rows)  # EPE on the rendered ground truth
    assert 'usable ' in out.splitlines()[0]
    assert '- SGBM initializer alone (the phase-1 pair of 160x96: 64x38, 112 disp, 1 OpenCV ' \
        'thread): ' in out
