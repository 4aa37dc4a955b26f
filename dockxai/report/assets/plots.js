/* dockxai report: draws each plotly figure of the page when it nears the screen.
 *
 * A figure is an empty div.plotly-lazy and, beside it, its JSON (script.plotly-figure data-for=ID,
 * written by dockxai/report/interactive.py). Once drawn, the div fires "dockxai:plotted".
 */
(function () {
  "use strict";
  var CONFIG = { displaylogo: false, responsive: true };

  function draw(div) {
    if (div.getAttribute("data-drawn")) { return; }
    div.setAttribute("data-drawn", "pending");
    var source = document.querySelector("script.plotly-figure[data-for='" + div.id + "']");
    var spec = JSON.parse(source.textContent);
    window.Plotly.newPlot(div, spec.data, spec.layout, CONFIG).then(function () {
      div.setAttribute("data-drawn", "yes");
      div.dispatchEvent(new CustomEvent("dockxai:plotted"));
    });
  }

  function start() {
    var divs = Array.prototype.slice.call(document.querySelectorAll("div.plotly-lazy"));
    if (!window.Plotly) { return; }
    if (!("IntersectionObserver" in window)) { divs.forEach(draw); return; }
    var observer = new IntersectionObserver(function (entries) {
      entries.forEach(function (entry) {
        if (entry.isIntersecting) { observer.unobserve(entry.target); draw(entry.target); }
      });
    }, { rootMargin: "400px 0px" });
    divs.forEach(function (div) { observer.observe(div); });
  }

  if (document.readyState === "loading") { document.addEventListener("DOMContentLoaded", start); } else { start(); }
})();
