"""Stack files (deploy/stacks/*.yaml): their schema, loading and what a host runs (`eyehand up`).

A stack lists services: a name, a host label, the `eyehand run` arguments (or a raw command),
optional environment and restart policy, with ${VAR} variables. `plan` turns a stack and a host
into the child processes to start; tools/up.py starts and supervises them.
"""

from __future__ import annotations

import re
import shlex
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from schemas.keys import check_name
from tools.processes import cli_argv
from tools.supervisor import RestartPolicy

STACK_DIR = Path(__file__).resolve().parents[1] / "deploy" / "stacks"
_VAR = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)\}")
ALL_HOSTS = "all"
STOP_SIGNALS = ("SIGTERM", "SIGINT")


class StackError(ValueError):
    """A stack file is missing, malformed, or asks for something that does not exist."""


class ServiceSpec(BaseModel):
    """One supervised process of a stack."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field(description="log prefix and identity; 1-64 of A-Z a-z 0-9 _ - .")
    host: str = Field("local", description="host label: `eyehand up --host LABEL` starts it")
    run: list[str] | str | None = Field(None, description="`eyehand run` arguments: service name and its options")
    command: list[str] | str | None = Field(None, description="a raw command instead of `run` (first word: executable)")
    env: dict[str, str] = Field(default_factory=dict, description="extra environment variables")
    supervise: dict[str, Any] = Field(default_factory=dict, description="RestartPolicy fields overriding the stack's")

    @field_validator("name", "host")
    @classmethod
    def _names(cls, value: str, info) -> str:
        return check_name("service" if info.field_name == "name" else "host", value)

    @field_validator("run", "command", mode="before")
    @classmethod
    def _argv(cls, value: Any) -> list[str] | None:
        if value is None:
            return None
        if not isinstance(value, str | list):
            raise ValueError(f"must be a list of words or one command line, got {value!r}")
        # YAML reads bare true/1 as bool/int: every word of a command line is a string.
        argv = shlex.split(value) if isinstance(value, str) else [str(v) for v in value]
        if not argv:
            raise ValueError("is empty")
        return argv

    @field_validator("env", mode="before")
    @classmethod
    def _env(cls, value: Any) -> Any:
        # YAML reads 0, true, 1.5 as numbers and booleans: environment values are strings.
        return {str(k): str(v) for k, v in value.items()} if isinstance(value, dict) else value

    @model_validator(mode="after")
    def _one_of(self) -> ServiceSpec:
        if (self.run is None) == (self.command is None):
            raise ValueError(f"service {self.name!r} needs exactly one of `run` (eyehand run ARGS) or `command`")
        return self


class Stack(BaseModel):
    """A stack file: services, the hosts they belong to, variables and supervision defaults."""

    model_config = ConfigDict(extra="forbid")

    name: str
    description: str = ""
    vars: dict[str, str] = Field(default_factory=dict, description="${name} in run/command/env; override with --set")
    env: dict[str, str] = Field(default_factory=dict, description="environment for every service")
    supervise: RestartPolicy = Field(default_factory=RestartPolicy)
    stop_signal: str = Field("SIGTERM", description="sent first on shutdown: SIGTERM or SIGINT")
    stop_grace: float = Field(5.0, gt=0, le=120, description="seconds from the stop signal to SIGKILL")
    services: list[ServiceSpec] = Field(min_length=1)

    @field_validator("vars", "env", mode="before")
    @classmethod
    def _strings(cls, value: Any) -> Any:
        return {str(k): "" if v is None else str(v) for k, v in value.items()} if isinstance(value, dict) else value

    @field_validator("stop_signal")
    @classmethod
    def _signal(cls, value: str) -> str:
        if value not in STOP_SIGNALS:
            raise ValueError(f"stop_signal {value!r} must be one of {', '.join(STOP_SIGNALS)}")
        return value

    @model_validator(mode="after")
    def _unique(self) -> Stack:
        names = [s.name for s in self.services]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"service names must be unique: {', '.join(dup)} repeated")
        return self

    def hosts(self) -> list[str]:
        return list(dict.fromkeys(s.host for s in self.services))


@dataclass
class Planned:
    """A service resolved for this host: what to execute, with which environment and restart policy."""

    name: str
    host: str
    argv: list[str]
    env: dict[str, str]
    policy: RestartPolicy


def stack_path(ref: str) -> Path:
    """A path to a YAML file, or a bare stack name found in deploy/stacks/."""
    path = Path(ref)
    if path.suffix not in (".yaml", ".yml") and "/" not in ref:
        path = STACK_DIR / f"{ref}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in STACK_DIR.glob("*.yaml"))
        raise StackError(f"stack {ref!r} not found ({path}); stacks in {STACK_DIR}: {', '.join(known)}")
    return path


def load_stack(path: Path) -> Stack:
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise StackError(f"{path}: not valid YAML: {exc}") from None
    if not isinstance(data, dict):
        raise StackError(f"{path}: a stack is a mapping with `name` and `services`, got {type(data).__name__}")
    try:
        return Stack.model_validate(data)
    except ValidationError as exc:
        raise StackError(f"{path}: {brief(exc)}") from None


def brief(exc: ValidationError) -> str:
    """One line per problem: where in the file, what is wrong, and the value found."""
    parts = []
    for err in exc.errors():
        where = ".".join(str(p) for p in err["loc"]) or "top level"
        found = f" (got {err['input']!r})" if err["type"] not in ("value_error", "missing") else ""
        parts.append(f"{where}: {err['msg'].removeprefix('Value error, ')}{found}")
    return "; ".join(parts)


def parse_sets(items: list[str]) -> dict[str, str]:
    out = {}
    for item in items:
        name, eq, value = item.partition("=")
        if not eq or not _VAR.fullmatch(f"${{{name}}}"):
            raise StackError(f"--set {item!r}: expected NAME=VALUE")
        out[name] = value
    return out


def substitute(text: str, variables: dict[str, str], where: str) -> str:
    def one(m: re.Match) -> str:
        if m.group(1) not in variables:
            known = ", ".join(sorted(variables)) or "none"
            raise StackError(f"{where}: unknown variable ${{{m.group(1)}}} (stack vars: {known}; add it or use --set)")
        return variables[m.group(1)]

    return _VAR.sub(one, text)


def eyehand_argv(run_args: list[str]) -> list[str]:
    """How `up` starts `eyehand run ...`: this interpreter, so a venv is kept without activating it."""
    return cli_argv("run", *run_args)


def plan(stack: Stack, host: str | None, sets: dict[str, str] | None = None) -> list[Planned]:
    """The services to start on `host` (all of them for 'all'), with variables filled in."""
    hosts = stack.hosts()
    if host is None:
        if len(hosts) > 1:
            raise StackError(f"stack {stack.name!r} spans hosts {', '.join(hosts)}: pick one with --host (or --host all)")
        host = hosts[0]
    if host != ALL_HOSTS and host not in hosts:
        raise StackError(f"host {host!r} has no services in stack {stack.name!r}; its hosts: {', '.join(hosts)}, all")
    unknown = set(sets or {}) - set(stack.vars)
    if unknown:
        raise StackError(f"--set {', '.join(sorted(unknown))}: not a variable of stack {stack.name!r} "
                         f"(its vars: {', '.join(sorted(stack.vars)) or 'none'})")
    variables = {**stack.vars, **(sets or {})}
    out = []
    for svc in stack.services:
        if host != ALL_HOSTS and svc.host != host:
            continue
        where = f"service {svc.name}"
        words = [substitute(w, variables, where) for w in (svc.run or svc.command or [])]
        argv = eyehand_argv(words) if svc.run is not None else words
        env = {k: substitute(v, variables, where) for k, v in {**stack.env, **svc.env}.items()}
        try:
            policy = RestartPolicy.model_validate({**stack.supervise.model_dump(), **svc.supervise})
        except ValidationError as exc:
            raise StackError(f"{where}: supervise: {brief(exc)}") from None
        out.append(Planned(svc.name, svc.host, argv, env, policy))
    return out


def display(argv: list[str]) -> str:
    """The command as a user would type it (`eyehand run ...` instead of the interpreter path)."""
    if argv[:3] == cli_argv():
        argv = ["eyehand", *argv[3:]]
    return shlex.join(argv)
