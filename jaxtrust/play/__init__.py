"""The human study's web play (section 6, C.8): ``python -m jaxtrust.play`` serves a
page on which a person plays the partner seat beside a run's trained learners, and
records every visit through ``jaxtrust.study.schema.StudyDB``. Nothing in the package
imports this layer; docs/STUDY.md describes the server.
"""
