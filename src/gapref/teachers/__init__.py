"""Who answers preference queries. A teacher is picked by name from :data:`TEACHERS`."""

from gapref.teachers.oracle import TEACHERS, OracleTeacher, SimulatedHuman, Teacher, make_teacher

__all__ = ["TEACHERS", "OracleTeacher", "SimulatedHuman", "Teacher", "make_teacher"]
