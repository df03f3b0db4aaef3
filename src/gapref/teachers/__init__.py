"""Who answers preference queries. A teacher is picked by name from :data:`TEACHERS`."""

from gapref.teachers.base import (
    ClipConfig,
    Teacher,
    TeacherContext,
    TeacherFactory,
    TeacherKnobs,
)
from gapref.teachers.oracle import (
    SCRIPTS,
    OracleTeacher,
    ScriptedTeacher,
    SimulatedHuman,
    make_script,
    scripted,
)
from gapref.teachers.web import PageConfig, WebTeacher

#: Every teacher by the name ``--teacher`` and the method presets give it.
TEACHERS: dict[str, TeacherFactory] = {
    "oracle": scripted("oracle"),
    "simulated_human": scripted("simulated_human"),
    "web": WebTeacher.from_context,
}


def make_teacher(name: str, ctx: TeacherContext) -> Teacher:
    """The teacher called ``name`` (one of :data:`TEACHERS`), built from ``ctx``."""
    return TEACHERS[name](ctx)


__all__ = [
    "SCRIPTS",
    "TEACHERS",
    "OracleTeacher",
    "ClipConfig",
    "PageConfig",
    "ScriptedTeacher",
    "SimulatedHuman",
    "Teacher",
    "TeacherContext",
    "TeacherKnobs",
    "WebTeacher",
    "make_script",
    "make_teacher",
]
