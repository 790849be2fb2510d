// The app shell: who is signed in (and the CSRF token), sign-out, and the #/ router that draws one page at a time.
import { api, setCsrfToken } from "./api.js";
import { clear, leavePage, message } from "./ui.js";
import { subjectsPage, subjectPage } from "./pages/subjects.js";
import { planPage, newPlanPage } from "./pages/plan.js";
import { comparePage } from "./pages/compare.js";
import { jobsPage } from "./pages/jobs.js";

const view = document.getElementById("view");
export const session = { me: null };

const ROUTES = [
  [/^\/?$/, () => subjectsPage],
  [/^\/subjects\/?$/, () => subjectsPage],
  [/^\/subjects\/(\d+)$/, () => subjectPage],
  [/^\/plans\/new$/, () => newPlanPage],
  [/^\/plans\/(\d+)$/, () => planPage],
  [/^\/compare$/, () => comparePage],
  [/^\/jobs$/, () => jobsPage],
];

function parseHash() {
  const raw = location.hash.replace(/^#/, "") || "/subjects";
  const [path, query = ""] = raw.split("?");
  return { path, params: new URLSearchParams(query) };
}

async function route() {
  leavePage();
  const { path, params } = parseHash();
  document.querySelectorAll("[data-nav]").forEach((a) => {
    const active = path.startsWith("/" + a.dataset.nav);
    if (active) a.setAttribute("aria-current", "page");
    else a.removeAttribute("aria-current");
  });
  for (const [pattern, page] of ROUTES) {
    const match = path.match(pattern);
    if (!match) continue;
    clear(view, message("Loading…", "info"));
    try {
      await page()(view, { args: match.slice(1).map(Number), params });
    } catch (err) {
      clear(view, message(err.message || String(err)));
    }
    // keyboard users start at the new page's content, unless the page put the focus somewhere itself
    if (!view.contains(document.activeElement)) view.focus({ preventScroll: true });
    return;
  }
  clear(view, message(`No such page: #${path}`));
}

async function start() {
  try {
    const me = await api.get("/auth/me");
    session.me = me;
    setCsrfToken(me.csrf_token);
    document.getElementById("whoami").textContent = `${me.user.username} · ${me.user.role} · ${me.user.team}`;
  } catch (err) {
    clear(view, message(err.message));
    return;
  }
  document.getElementById("logout").addEventListener("click", async () => {
    try {
      await api.post("/auth/logout");
    } catch {
      /* signed out already, or the server is gone: the login page says which on the next sign-in */
    }
    location.assign("/login");
  });
  window.addEventListener("hashchange", route);
  await route();
}

start();
