"""Subcommands of the robocell CLI."""
