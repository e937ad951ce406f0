# SPDX-License-Identifier: MIT
"""What the study tests share: one StudyRunner for the session (the small iiwa study, the
detection runs and the payload runs are computed once in the xdist worker of the group
"iiwa_study")."""

import pytest

from lagrangian_gp.studies.runner import StudyRunner


@pytest.fixture(scope="session")
def study_runner():
    with StudyRunner() as runner:
        yield runner
