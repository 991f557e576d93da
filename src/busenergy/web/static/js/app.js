// The display: views by hash route, live from the SSE stream (issue 10).
//   #/                 fleet view (dispatcher)
//   #/vehicle/<id>     driver view (one bus, full screen)
//   #/route/<id>       route view (profiles, past trips, map); #/routes lists the routes
//   #/trip/<id>        trip view (a finished trip replayed)
import { onConnection } from "./api.js";
import { fleetView } from "./fleet.js";
import { driverView } from "./driver.js";
import { routeView, routesView } from "./route.js";
import { tripView } from "./trip.js";
import { h } from "./format.js";

const VIEWS = [
  [/^#?\/?$/, "fleet", () => fleetView],
  [/^#\/vehicle\/(.+)$/, "vehicle", () => driverView],
  [/^#\/routes\/?$/, "route", () => routesView],
  [/^#\/route\/(.+)$/, "route", () => routeView],
  [/^#\/trip\/(.+)$/, "trip", () => tripView],
];

const main = document.getElementById("view");
let cleanup = null;

function route() {
  if (cleanup) { try { cleanup(); } catch (e) { console.error(e); } cleanup = null; }
  main.replaceChildren();
  const hash = location.hash || "#/";
  for (const [re, name, view] of VIEWS) {
    const m = hash.match(re);
    if (!m) continue;
    const param = m[1] ? decodeURIComponent(m[1]) : null;
    document.body.dataset.view = name;
    for (const a of document.querySelectorAll("[data-nav]")) {
      if (a.dataset.nav === name) a.setAttribute("aria-current", "page");
      else a.removeAttribute("aria-current");
    }
    cleanup = view()(main, param) || null;
    return;
  }
  document.body.dataset.view = "missing";
  main.append(h("section", { class: "panel" }, h("h1", {}, "Not found"),
    h("p", {}, "No such view. "), h("a", { href: "#/" }, "Back to the fleet")));
}

const conn = document.getElementById("conn");
const banner = document.getElementById("banner");
onConnection((state) => {
  conn.dataset.state = state;
  conn.querySelector(".conn-text").textContent =
    state === "live" ? "live" : state === "lost" ? "connection lost" : "connecting…";
  banner.hidden = state !== "lost";
  document.body.classList.toggle("is-offline", state === "lost");
});

window.addEventListener("hashchange", route);
route();
