"""Hooks of ``hms run``'s job: what runs after every step, whatever its outcome."""

from dagster import HookContext, failure_hook, success_hook


def _release(context: HookContext) -> None:
    from hms.core.memory import release_memory

    release_memory()


@success_hook(name="give_memory_back_after_success")
def give_memory_back_after_success(context: HookContext) -> None:
    """After each asset or check: what it read and let go is given back to the OS, so that
    ``hms run``'s one process (every step runs in it) does not carry one stage's freed memory
    into the next (:mod:`hms.core.memory`)."""
    _release(context)


@failure_hook(name="give_memory_back_after_failure")
def give_memory_back_after_failure(context: HookContext) -> None:
    _release(context)


#: the hooks ``hms run`` attaches to its job
RUN_HOOKS = {give_memory_back_after_success, give_memory_back_after_failure}
