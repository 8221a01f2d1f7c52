"""The real-data report's figures (matplotlib, PNG): the ball's errors per model and
per held-out light, two held-out photographs beside each model's prediction, and the
measured materials' errors and renders."""

from __future__ import annotations

import pathlib

import numpy as np

from lumo.fitting.predict import started_at
from lumo.studies.real.evaluate import heldout_spec


def _fitted(result) -> dict:
    """A `result.json`'s fitted values, name -> value."""
    return {k: p["value"] for k, p in result["parameters"].items()}


def _tone(image):
    """Linear values for display: clipped to [0, 1], gamma 2.2."""
    return np.clip(image, 0.0, 1.0) ** (1 / 2.2)


def write_figures(rows, per_light, cases, results, output, data_root) -> list[pathlib.Path]:
    """Write the figures of the suites that have rows into `output`.

    Arguments:
        rows: suite (`ball`, `gray`, `measured`) -> the report's rows.
        per_light: ball model -> (held-out lights, the RMSE on each).
        cases: case name -> `lumo.fitting.suite.Case`.
        results: case name -> its `result.json`, parsed.
        output: the report folder.
        data_root: the real data.

    Returns:
        The files written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    if rows["ball"]:
        fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4))
        models = [r["model"] for r in rows["ball"]]
        x = np.arange(len(models))
        ax.bar(x - 0.2, [r["fit_relative"] for r in rows["ball"]], 0.4, label="fit lights")
        ax.bar(x + 0.2, [r["heldout_relative"] for r in rows["ball"]], 0.4,
               label="held-out lights")
        ax.set_xticks(x, models, rotation=30, ha="right")
        ax.set_ylabel("relative RMSE")
        ax.set_title("DiLiGenT ball: error per model")
        ax.legend()
        from lumo.fitting.photometric import load_set

        data = load_set(pathlib.Path(data_root) / "diligent_ball")
        for label, (held, errors) in per_light.items():
            angle = np.degrees(np.arccos(np.clip(data.directions[held, 2], -1, 1)))
            order = np.argsort(angle)
            bx.plot(angle[order], np.asarray(errors)[order], ".-", label=label, alpha=0.8)
        bx.set_xlabel("held-out light's angle from the camera (degrees)")
        bx.set_ylabel("RMSE")
        bx.set_title("held-out error per light")
        bx.legend(fontsize=7)
        fig.tight_layout()
        written.append(output / "ball_errors.png")
        fig.savefig(written[-1], dpi=110)
        plt.close(fig)
        written.append(_ball_images(rows, cases, results, output, data_root, plt))
    if rows["measured"]:
        models = sorted({r["model"] for r in rows["measured"]}, reverse=True)
        materials = list(dict.fromkeys(r["material"] for r in rows["measured"]))
        table = {(r["material"], r["model"]): r["fit_relative"] for r in rows["measured"]}
        fig, ax = plt.subplots(figsize=(9, 4))
        x = np.arange(len(materials))
        w = 0.8 / len(models)
        for k, model in enumerate(models):
            ax.bar(x + (k - (len(models) - 1) / 2) * w,
                   [table.get((m, model), np.nan) for m in materials], w, label=model)
        ax.set_xticks(x, materials, rotation=30, ha="right")
        ax.set_ylabel("relative RMSE")
        # A linear axis from 0: a log axis starting near the smallest bar (0.055 on
        # the measured set) makes its gaps look several times what they are.
        ax.set_ylim(bottom=0)
        ax.set_title("measured materials: fit error per model")
        ax.legend()
        fig.tight_layout()
        written.append(output / "measured_errors.png")
        fig.savefig(written[-1], dpi=110)
        plt.close(fig)
        written.append(_measured_images(rows, cases, results, output, plt))
    return written


def _measured_images(rows, cases, results, output, plt, target: int = 1) -> pathlib.Path:
    """Each material's reference sphere beside each model's fit, under one set-up."""
    from lumo.fitting.problem import Problem

    models = sorted({r["model"] for r in rows["measured"]}, reverse=True)
    materials = list(dict.fromkeys(r["material"] for r in rows["measured"]))
    fig, axes = plt.subplots(len(materials), 1 + len(models),
                             figsize=(1.8 * (1 + len(models)), 1.8 * len(materials)),
                             squeeze=False)
    for row, material in enumerate(materials):
        reference = None
        for col, model in enumerate(models, start=1):
            name = f"real_measured/{material}_{model}"
            if name not in results:
                continue
            spec = cases[name].spec
            parameters = started_at(spec, _fitted(results[name]))
            problem = Problem(spec.replace(targets=(spec.targets[target],),
                                           parameters=parameters))
            reference = problem.targets[0]
            scale = max(float(np.percentile(reference, 99)), 1e-6)
            axes[row][col].imshow(_tone(problem.renderer.render(problem.x_init)[0] / scale))
        if reference is not None:
            scale = max(float(np.percentile(reference, 99)), 1e-6)
            axes[row][0].imshow(_tone(reference / scale))
        axes[row][0].set_ylabel(material, fontsize=7)
    return _save_grid(fig, axes, ["measured"] + models, output / "measured_images.png", plt)


def _save_grid(fig, axes, titles, path, plt) -> pathlib.Path:
    """An image grid without ticks, the titles over its first row, saved as PNG."""
    for row in axes:
        for ax in row:
            ax.set_xticks([])
            ax.set_yticks([])
    for ax, title in zip(axes[0], titles, strict=True):
        ax.set_title(title, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _ball_images(rows, cases, results, output, data_root, plt) -> pathlib.Path:
    """Two held-out photographs and each model's prediction of them."""
    from lumo.fitting.problem import Problem

    spec0 = cases["real_ball/" + rows["ball"][0]["model"]].spec
    heldout, held = heldout_spec(spec0, data_root)
    # The held-out light nearest the camera and the one farthest from it.
    z = [t.set["light_z"] for t in heldout.targets]
    picks = [int(np.argmax(z)), int(np.argmin(z))]
    columns = ["photograph"] + [r["model"] for r in rows["ball"]]
    fig, axes = plt.subplots(len(picks), len(columns), figsize=(2.1 * len(columns), 4.6),
                             squeeze=False)
    renders = {}
    for r in rows["ball"]:
        case = cases["real_ball/" + r["model"]]
        spec, _ = heldout_spec(case.spec, data_root)  # the fit lights' own parameters left
        parameters = started_at(spec, _fitted(results["real_ball/" + r["model"]]))
        spec = spec.replace(targets=tuple(spec.targets[i] for i in picks),
                            parameters=parameters)
        problem = Problem(spec)
        renders[r["model"]] = (problem.renderer.render(problem.x_init), problem.targets)
    targets = next(iter(renders.values()))[1]
    scale = float(np.percentile(targets[targets > 0], 99.5))
    for row, i in enumerate(picks):
        axes[row][0].imshow(_tone(targets[row] / scale))
        axes[row][0].set_ylabel(f"light {held[i] + 1}")
        for col, r in enumerate(rows["ball"], start=1):
            axes[row][col].imshow(_tone(renders[r["model"]][0][row] / scale))
    return _save_grid(fig, axes, columns, output / "ball_heldout.png", plt)
