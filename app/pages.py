"""The dashboard's pages, one record each: what ``main.py`` draws, what ``state.py`` keeps, what the tests check.

A page is one :class:`PageRecord`: its file in ``app/views/``, title, icon, URL path and sidebar
section; the key prefixes of its value widgets (kept across page switches by
``state.keep_widget_state``); and the background jobs it starts - the session key and URL query
parameter that name a job (``?run=...``), and the job's kind. Adding a page is its file plus one
record here: the navigation, the kept inputs and the job ids in the URL follow from the record.
No streamlit import.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class JobSlot:
    """A job a page starts: ``key`` names it in the session and in the URL, ``kind`` is ``app.jobs.Job.kind``."""

    key: str
    kind: str


@dataclass(frozen=True)
class PageRecord:
    file: str  # in app/views/
    title: str
    icon: str  # a Material icon of Streamlit's bundled font (drawn in the sidebar, fetched from nowhere)
    url_path: str
    section: str
    widget_prefixes: tuple[str, ...] = ()  # value widgets with these key prefixes survive page switches
    jobs: tuple[JobSlot, ...] = ()
    default: bool = False

    @property
    def view(self) -> str:
        """The page's script as AppTest names it (``views/design.py``)."""
        return f"views/{self.file}"


PLAN, RUN, YOU = "Plan a study", "Run a real study", "Your work"
RUN_JOB, COMPARE_JOB, TOY_JOB, SWEEP_JOB = (JobSlot("run", "design"), JobSlot("compare", "compare"),
                                            JobSlot("toy", "toy"), JobSlot("sweep", "sweep"))
CALIBRATE_JOB, REPLAN_JOB = JobSlot("fit", "calibrate"), JobSlot("replan", "replan")
MRT_SIZE_JOB = JobSlot("mrtsize", "mrt-size")
CEILING_JOB, CEILINGS_JOB = JobSlot("ceiling", "ceiling"), JobSlot("ceilings", "ceiling")

PAGES: tuple[PageRecord, ...] = (
    PageRecord("design.py", "Design & simulate", ":material/tune:", "design", PLAN, ("cfg.", "design.", "mrt."),
               (RUN_JOB, MRT_SIZE_JOB, CEILING_JOB), default=True),
    PageRecord("compare.py", "Compare", ":material/compare_arrows:", "compare", PLAN, ("cmp.", "toy."),
               (COMPARE_JOB, TOY_JOB, CEILINGS_JOB)),
    PageRecord("calibrate.py", "Calibrate to data", ":material/query_stats:", "calibrate", PLAN, ("cal.",),
               (CALIBRATE_JOB,)),
    PageRecord("scenarios.py", "Scenarios", ":material/grid_view:", "scenarios", PLAN, ("sweep.",), (SWEEP_JOB,)),
    PageRecord("plan.py", "Study plan", ":material/calendar_month:", "plan", PLAN),
    PageRecord("method.py", "Method", ":material/menu_book:", "method", PLAN),
    PageRecord("real_study.py", "Run a study", ":material/play_circle:", "run", RUN, ("study.",), (REPLAN_JOB,)),
    PageRecord("workspace.py", "My workspace", ":material/folder_special:", "workspace", YOU, ("ws.",)),
)


def widget_prefixes() -> tuple[str, ...]:
    """Every page's kept widget prefixes."""
    return tuple(p for page in PAGES for p in page.widget_prefixes)


def job_slots() -> tuple[JobSlot, ...]:
    return tuple(j for page in PAGES for j in page.jobs)


def page(file: str) -> PageRecord:
    return next(p for p in PAGES if p.file == file)
