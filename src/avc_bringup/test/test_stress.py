"""`./avc test --stress N`: its arguments, and the per-test tally of the runs' JUnit reports."""

from __future__ import annotations

from pathlib import Path

import pytest

from avc_bringup import testing

REPORT = """<?xml version="1.0" encoding="utf-8"?>
<testsuites><testsuite name="pytest" tests="3">
<testcase classname="test.test_rig" name="test_a" time="1.0"/>
<testcase classname="test.test_rig" name="test_b[x]" time="1.0">{b}</testcase>
<testcase classname="test.test_rig" name="test_c"><skipped message="no jackd"/></testcase>
</testsuite></testsuites>
"""


def test_arguments() -> None:
    assert testing.parse_stress(['--stress', '3']) == (3, False, [])
    assert testing.parse_stress(['-x', '--stress', '2', '--hog', '-k', 'rig']) == (
        2, True, ['-x', '-k', 'rig'])
    for bad in (['--stress'], ['--stress', '0'], ['--stress', 'many']):
        with pytest.raises(ValueError, match='--stress needs'):
            testing.parse_stress(bad)
    assert testing.main(['--stress', '0']) == 2


def test_tally_counts_each_test_over_the_runs(tmp_path: Path) -> None:
    reports = []
    for k, b in enumerate(('', '<failure message="timed out"/>', '<error message="setup"/>')):
        path = tmp_path / f'run{k}.xml'
        path.write_text(REPORT.format(b=b))
        reports.append(testing.outcomes(path))
    reports.append({})  # a run that ended before reporting: every test failed in it
    table = testing.tally(reports)
    assert table['test.test_rig::test_a'] == {'passed': 3, 'failed': 1}
    assert table['test.test_rig::test_b[x]'] == {'passed': 1, 'failed': 3}
    assert table['test.test_rig::test_c'] == {'skipped': 3, 'failed': 1}
