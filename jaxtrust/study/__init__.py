"""The human study (section 6, C.7-C.8): its records (an SQLite schema and its one
writer), the assignment of methods and layouts, and the analysis of Tables 4-6.

The web server that runs the sessions writes through ``schema.StudyDB``; ``python -m
jaxtrust.study export|analyze`` reads the database (``migrate`` brings an earlier
schema version's to this one). Nothing in the package imports
this layer. The full description is docs/STUDY.md.
"""
