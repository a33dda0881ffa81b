"""The one error every importer raises: a log or column map that cannot be imported."""


class MapError(ValueError):
  """A column map or log that cannot be imported; the message names the map field."""
