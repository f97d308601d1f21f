"""One module per ``selfodom-data`` command; each registers itself on ``selfodom_data.cli`` apps."""


def label_kwargs(eps_mode: str, min_points: int, device: str, output: str) -> dict[str, object]:
    """Options of the labelling pass of ``build ... --depth-model`` (see ``selfodom_data.labels``)."""
    return {"eps_mode": str(eps_mode), "min_points": int(min_points), "device": str(device),
            "output": str(output)}
