"""Everything that knows about FMUs, in one place (placeholder: the module guide follows the split)."""
