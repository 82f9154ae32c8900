"""``robopocket study``: the data-efficiency study, resumable, with bootstrap intervals
(docs/study.md). ROS-free: the instant-PI arm runs through the nodes as the demo's does."""

from robopocket_ros.study.errors import StudyError, StudyStopped
from robopocket_ros.study.plan import StudyPlan
from robopocket_ros.study.run import run_study

__all__ = ['StudyError', 'StudyPlan', 'StudyStopped', 'run_study']
