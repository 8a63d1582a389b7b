"""The `cody` command line (installed as the package ``cody_cli``)."""
