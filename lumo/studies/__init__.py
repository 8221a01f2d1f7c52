"""Studies built on the library: the stress matrix (`lumo stress`), the real-data report
(`lumo real`) and the figures of error against time (`lumo report`).

Modules:
    stress: the stress matrix, fits at the edges of the models, each with a verdict.
    real: the real-data fits and their report (a package).
    report: error against run time, from the `result.json` files of real fits.

They use `lumo.fitting`, `lumo.batch` and below; nothing in the library imports them.
"""
