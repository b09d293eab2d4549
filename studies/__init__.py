"""Research scripts beside the packages (not installed): the thesis's chapter-4 findings
measured with truth (``python -m studies.findings``) and the tuning study
(``python -m studies.tuning_study``). Run them from the repository root, where this folder
is importable; they use the installed ``jaxest`` and ``tuning``."""
