"""Studies built on the library: the stress matrix (`lumo stress`), the real-data report
(`lumo real`) and the figures of error against time (`lumo report`).

They use `lumo.fitting`, `lumo.batch` and below; nothing in the library imports them.
"""
