"""Every scenario table, typed and validated once at load (the bottom of ``edl/``: imports only
``edl.errors``, ``correlator`` and ``guidance``)."""
