"""Package data: ``diffbot.xml``, the MJCF of one robot (installed as ``sjrl.models``)."""
