"""The local process launcher (``mtst run``) and the router command."""
