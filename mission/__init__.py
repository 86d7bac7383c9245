"""The application, in floors whose imports point down: ``model`` (what a mission is; pure),
``flight`` (one drone's trips), ``results`` (what a run leaves behind), ``swarm`` (the
processes), ``live`` (views), ``cli`` (the commands). See ``ARCHITECTURE.md``."""
