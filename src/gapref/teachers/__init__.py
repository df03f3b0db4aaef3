"""Who answers preference queries. A teacher is picked by name from :data:`TEACHERS`."""

from gapref.teachers.base import (
    ClipConfig,
    Teacher,
    TeacherContext,
    TeacherFactory,
    TeacherKnobs,
    TeacherNeeds,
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


#: What each teacher needs of the run (a page, clip-length segments), by the same names.
NEEDS: dict[str, TeacherNeeds] = {
    "oracle": TeacherNeeds(),
    "simulated_human": TeacherNeeds(),
    "web": TeacherNeeds(page=True, segment_seconds=1.5),  # clips of ~1.5 s
}


def needs_of(name: str | None) -> TeacherNeeds:
    """What teacher ``name`` needs (None, a teacher not given: a scripted one's nothing)."""
    return NEEDS.get(name, TeacherNeeds()) if name is not None else TeacherNeeds()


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
    "TeacherNeeds",
    "WebTeacher",
    "make_script",
    "make_teacher",
    "needs_of",
    "NEEDS",
]
