"""Raw demonstrations as recorded (docs/raw-format.md): the readers of one episode folder (``episode``)
and the example dataset generator (``demo``)."""
