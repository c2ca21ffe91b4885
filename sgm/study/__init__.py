"""The paper's user study (Table 5): build a blinded study folder, serve a rating page, report.

``sgm.study.build`` samples the same conditions for every checkpoint and the ground truth and
writes blinded clips; ``sgm.study.server`` is the local rating app (standard library HTTP
server, SQLite); ``sgm.study.report`` writes Table 5 with Krippendorff's alpha
(``sgm.study.alpha``).
"""
