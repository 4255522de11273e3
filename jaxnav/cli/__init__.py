"""The command-line tools: `train` (`python train.py`) and `eval` (`python eval.py`); each
parses its flags into the configs of `jaxnav.config` and calls the Python APIs."""
