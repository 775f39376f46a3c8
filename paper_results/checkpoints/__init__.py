"""The default scene's shipped checkpoints, installed by the wheel as the package `slide_checkpoints`
(pyproject.toml maps this folder to it; `slide.paths` finds it with importlib.resources). Its
sub-folders are data: robust-ra/, marginal-ra/, slide/ (policies) and predictors/."""
