/* dockxai report: the tree explorer and the linked scenario views.
 *
 * Reads the page's JSON data (script#dockxai-data, written by dockxai/report/interactive.py):
 *   meta       state and action names, units, action scales, the harbour's water, hull and berth;
 *   trees      label -> flat node arrays in raw units and each leaf's [intercept, coefficients] per output;
 *   explorer   {order: [labels]};
 *   scenarios  name -> per second: pose, states, both actions (physical units), each tree's leaf.
 * Draws SVG itself; plotly (inlined in the page, drawn by plots.js) shows the action panels; no network request.
 */
(function () {
  "use strict";
  var source = document.getElementById("dockxai-data");
  if (!source) { return; }
  var DATA = JSON.parse(source.textContent);
  var META = DATA.meta || {};
  var TREES = DATA.trees || {};
  var NS = "http://www.w3.org/2000/svg";
  var FONT = "11px system-ui, sans-serif";

  function svg(tag, attributes, parent) {
    var element = document.createElementNS(NS, tag);
    Object.keys(attributes || {}).forEach(function (key) { element.setAttribute(key, attributes[key]); });
    if (parent) { parent.appendChild(element); }
    return element;
  }

  function tag(name, attributes, parent, text) {
    var element = document.createElement(name);
    Object.keys(attributes || {}).forEach(function (key) { element.setAttribute(key, attributes[key]); });
    if (text !== undefined) { element.textContent = text; }
    if (parent) { parent.appendChild(element); }
    return element;
  }

  function num(value, digits) {
    if (value === null || value === undefined || !isFinite(value)) { return "–"; }
    digits = digits || 4;
    var size = Math.abs(value);
    if (size !== 0 && (size >= 1e5 || size < 1e-3)) { return value.toExponential(digits - 1).replace(/-/g, "−"); }
    return String(Number(value.toPrecision(digits))).replace(/-/g, "−");
  }

  function count(value) { return Number(value).toLocaleString("en-US"); }

  function unitText(unit) { return unit ? " " + unit : ""; }

  function stateName(j) { return META.states[j]; }

  function stateUnit(j) { return META.state_units[j] || ""; }

  var ruler = document.createElement("canvas").getContext("2d");
  function textWidth(text) { ruler.font = FONT; return ruler.measureText(text).width; }

  /* ---- trees ---- */

  function TreeInfo(tree) {
    var n = tree.left.length, parent = new Array(n).fill(-1), depth = new Array(n).fill(0);
    for (var i = 0; i < n; i++) {
      if (tree.left[i] >= 0) {
        parent[tree.left[i]] = i; parent[tree.right[i]] = i;
      }
    }
    for (var k = 0; k < n; k++) {  // node ids grow from the root in every dockxai tree, but do not rely on it
      var d = 0, p = parent[k];
      while (p >= 0) { d++; p = parent[p]; }
      depth[k] = d;
    }
    this.tree = tree; this.parent = parent; this.depth = depth;
  }

  TreeInfo.prototype.isLeaf = function (n) { return this.tree.left[n] < 0; };

  TreeInfo.prototype.path = function (leaf) {  // [[node, wentLeft], ...] from the root to `leaf`
    var steps = [], child = leaf, p = this.parent[leaf];
    while (p >= 0) { steps.unshift([p, this.tree.left[p] === child]); child = p; p = this.parent[p]; }
    return steps;
  };

  TreeInfo.prototype.leavesUnder = function (n) {
    if (this.isLeaf(n)) { return 1; }
    return this.leavesUnder(this.tree.left[n]) + this.leavesUnder(this.tree.right[n]);
  };

  TreeInfo.prototype.split = function (n) {
    var f = this.tree.feature[n];
    return { name: stateName(f), text: "≤ " + num(this.tree.threshold[n]) + unitText(stateUnit(f)) };
  };

  TreeInfo.prototype.leafModel = function (n, output) {
    var row = this.tree.model[n][output];
    return { intercept: row[0], coef: row.slice(1) };
  };

  function equationText(model, action) {
    var text = action + " = " + num(model.intercept);
    model.coef.forEach(function (c, j) {
      if (c === 0 || c === null) { return; }
      text += (c < 0 ? " − " : " + ") + num(Math.abs(c)) + " × " + stateName(j);
    });
    return text;
  }

  function physicalNote(action) {
    var j = META.actions.indexOf(action);
    if (j < 0) { return ""; }
    var offset = META.offset[j] ? " + " + num(META.offset[j]) : "";
    return "normalized to [−1, 1]: " + action + " (" + META.action_units[j] + ") = " + num(META.scale[j]) + " × " +
      action + offset + ", clipped to [" + num(META.low[j]) + ", " + num(META.high[j]) + "]";
  }

  function TreeExplorer(root) {
    var self = this;
    this.root = root;
    this.kind = root.querySelector(".te-kind");
    this.action = root.querySelector(".te-action");
    this.depth = root.querySelector(".te-depth");
    this.canvas = root.querySelector(".te-canvas");
    this.detail = root.querySelector(".te-detail");
    this.summary = root.querySelector(".te-summary");
    this.entries = [];  // {kind, kindLabel, action, depth, label, output}
    ((DATA.explorer || {}).order || []).forEach(function (label) {
      var tree = TREES[label];
      if (!tree) { return; }
      if (tree.action) {
        self.entries.push({ kind: tree.kind, kindLabel: tree.kind_label, action: tree.action, depth: tree.depth,
                            label: label, output: 0 });
      } else {
        tree.outputs.forEach(function (action, k) {
          self.entries.push({ kind: tree.kind, kindLabel: tree.kind_label, action: action, depth: null, label: label,
                              output: k });
        });
      }
    });
    var kinds = [];
    this.entries.forEach(function (e) {
      if (!kinds.some(function (k) { return k[0] === e.kind; })) { kinds.push([e.kind, e.kindLabel]); }
    });
    kinds.forEach(function (k) { tag("option", { value: k[0] }, self.kind, k[1]); });
    this.kind.addEventListener("change", function () { self.fillActions(); self.showSelected(); });
    this.action.addEventListener("change", function () { self.fillDepths(); self.showSelected(); });
    this.depth.addEventListener("change", function () { self.showSelected(); });
    root.querySelector(".te-unfold").addEventListener("click", function () { self.folded = {}; self.render(); });
    root.querySelector(".te-fold").addEventListener("click", function () { self.foldBelow(3); self.render(); });
    if (!this.entries.length) { this.canvas.textContent = "No tree with linear leaves was fitted."; return; }
    var start = this.entries.filter(function (e) { return e.kind === "ort"; });
    start = start.length ? start : this.entries;
    var preferred = start.filter(function (e) { return e.action === "f3"; });
    start = preferred.length ? preferred : start;
    var shallow = start.filter(function (e) { return e.depth === null || e.depth <= 3; });
    shallow.sort(function (a, b) { return (b.depth || 0) - (a.depth || 0); });
    var first = shallow.length ? shallow[0] : start[0];
    this.select(first.label, first.output);
    window.addEventListener("resize", function () { self.render(); });
  }

  TreeExplorer.prototype.matching = function (kind, action) {
    return this.entries.filter(function (e) { return e.kind === kind && (action === undefined || e.action === action); });
  };

  TreeExplorer.prototype.fillActions = function () {
    var self = this, previous = this.action.value, seen = {};
    this.action.innerHTML = "";
    this.matching(this.kind.value).forEach(function (e) {
      if (!seen[e.action]) { seen[e.action] = true; tag("option", { value: e.action }, self.action, e.action); }
    });
    if (seen[previous]) { this.action.value = previous; }
    this.fillDepths();
  };

  TreeExplorer.prototype.fillDepths = function () {
    var self = this, previous = this.depth.value, entries = this.matching(this.kind.value, this.action.value);
    this.depth.innerHTML = "";
    entries.forEach(function (e) {
      tag("option", { value: e.depth === null ? "" : String(e.depth) }, self.depth,
          e.depth === null ? "one tree for all actions" : String(e.depth));
    });
    this.depth.disabled = entries.length < 2;
    if (entries.some(function (e) { return String(e.depth === null ? "" : e.depth) === previous; })) {
      this.depth.value = previous;
    }
  };

  TreeExplorer.prototype.showSelected = function () {
    var depth = this.depth.value, entry = this.matching(this.kind.value, this.action.value).filter(function (e) {
      return String(e.depth === null ? "" : e.depth) === depth;
    })[0];
    if (entry) { this.show(entry.label, entry.output); }
  };

  TreeExplorer.prototype.select = function (label, output) {
    var entry = this.entries.filter(function (e) { return e.label === label && e.output === output; })[0];
    if (!entry) { return false; }
    this.kind.value = entry.kind; this.fillActions();
    this.action.value = entry.action; this.fillDepths();
    this.depth.value = entry.depth === null ? "" : String(entry.depth);
    this.show(label, output);
    return true;
  };

  TreeExplorer.prototype.show = function (label, output) {
    this.label = label; this.output = output;
    this.info = new TreeInfo(TREES[label]);
    this.selected = null;
    this.foldBelow(3);
    var tree = TREES[label];
    this.summary.textContent = tree.title + ": " + count(tree.left.filter(function (c) { return c < 0; }).length) +
      " leaves, depth " + tree.max_depth + ", " + count(tree.samples[0]) + " training samples";
    this.detail.textContent = "Click a split to fold or unfold it; hover over or click a leaf for its linear model.";
    this.render();
  };

  TreeExplorer.prototype.foldBelow = function (level) {
    var info = this.info, folded = {};
    if (info) {
      info.depth.forEach(function (d, n) { if (d >= level && !info.isLeaf(n)) { folded[n] = true; } });
    }
    this.folded = folded;
  };

  TreeExplorer.prototype.reveal = function (leaf) {  // unfold the path to `leaf`, mark it and explain it
    var self = this;
    this.info.path(leaf).forEach(function (step) { delete self.folded[step[0]]; });
    this.selected = leaf;
    this.render();
    this.explainLeaf(leaf);
  };

  TreeExplorer.prototype.boxLines = function (n) {
    var info = this.info, tree = info.tree, samples = tree.samples[n];
    var share = " (" + num(100 * samples / tree.samples[0], 3) + " %)";
    if (!info.isLeaf(n)) {
      var split = info.split(n), lines = [split.name, split.text, "n = " + count(samples) + share];
      if (this.folded[n]) { lines.push("▸ " + info.leavesUnder(n) + " leaves folded"); }
      return lines;
    }
    var model = info.leafModel(n, this.output), terms = model.coef.filter(function (c) { return c !== 0; }).length;
    return ["leaf " + n, "n = " + count(samples) + share,
            terms ? "linear in " + terms + " state" + (terms > 1 ? "s" : "") : "constant " + num(model.intercept)];
  };

  TreeExplorer.prototype.render = function () {
    var self = this, info = this.info;
    if (!info) { return; }
    var tree = info.tree, slots = 0, slot = {}, visible = [];
    (function visit(n) {
      visible.push(n);
      if (info.isLeaf(n) || self.folded[n]) { slot[n] = slots++; return; }
      visit(tree.left[n]); visit(tree.right[n]);
      slot[n] = (slot[tree.left[n]] + slot[tree.right[n]]) / 2;
    })(0);
    var lines = {}, width = 96;
    visible.forEach(function (n) {
      lines[n] = self.boxLines(n);
      lines[n].forEach(function (line) { width = Math.max(width, textWidth(line) + 16); });
    });
    width = Math.min(width, 190);
    var gap = 10, lineHeight = 14, rowGap = 34, margin = 8, levels = 0;
    visible.forEach(function (n) { levels = Math.max(levels, info.depth[n] + 1); });
    var boxHeight = function (n) { return lines[n].length * lineHeight + 10; };
    var rowHeight = 4 * lineHeight + 10 + rowGap;
    var naturalWidth = slots * (width + gap) - gap + 2 * margin;
    var naturalHeight = levels * rowHeight - rowGap + 2 * margin;
    var room = this.canvas.clientWidth || naturalWidth;
    var scale = naturalWidth > room ? Math.max(0.72, room / naturalWidth) : 1;
    this.canvas.innerHTML = "";
    var drawing = svg("svg", { width: Math.round(naturalWidth * scale), height: Math.round(naturalHeight * scale),
                               viewBox: "0 0 " + naturalWidth + " " + naturalHeight, "class": "te-tree",
                               role: "img", "aria-label": TREES[this.label].title }, this.canvas);
    var x = function (n) { return margin + slot[n] * (width + gap) + width / 2; };
    var y = function (n) { return margin + info.depth[n] * rowHeight; };
    var onPath = {};
    if (this.selected !== null) {
      info.path(this.selected).forEach(function (step) { onPath[step[0]] = true; });
      onPath[this.selected] = true;
    }
    var edges = svg("g", { "class": "te-edges" }, drawing);
    visible.forEach(function (n) {
      if (info.isLeaf(n) || self.folded[n]) { return; }
      [[tree.left[n], "yes"], [tree.right[n], "no"]].forEach(function (pair) {
        var child = pair[0], x0 = x(n), y0 = y(n) + boxHeight(n), x1 = x(child), y1 = y(child), middle = (y0 + y1) / 2;
        svg("path", { d: "M" + x0 + "," + y0 + " C" + x0 + "," + middle + " " + x1 + "," + middle + " " + x1 + "," + y1,
                      "class": "te-edge" + (onPath[n] && onPath[child] ? " on-path" : "") }, edges);
        var label = svg("text", { x: x0 + 0.3 * (x1 - x0) + (pair[1] === "yes" ? -6 : 6), y: y0 + 0.3 * (y1 - y0) + 4,
                                  "class": "te-edge-label", "text-anchor": pair[1] === "yes" ? "end" : "start" }, edges);
        label.textContent = pair[1];
      });
    });
    var rootSamples = tree.samples[0];
    visible.forEach(function (n) {
      var leaf = info.isLeaf(n), folded = !leaf && self.folded[n];
      var group = svg("g", { "class": "te-node " + (leaf ? "leaf" : folded ? "split folded" : "split") +
                                   (onPath[n] ? " on-path" : "") + (n === self.selected ? " selected" : ""),
                             "data-node": n, transform: "translate(" + (x(n) - width / 2) + "," + y(n) + ")",
                             tabindex: 0 }, drawing);
      var title = svg("title", {}, group);
      title.textContent = leaf ? equationText(info.leafModel(n, self.output), tree.outputs[self.output]) +
        "\n(" + physicalNote(tree.outputs[self.output]) + ")" : (folded ? "click to unfold" : "click to fold");
      svg("rect", { width: width, height: boxHeight(n), rx: 5, ry: 5, "class": "te-box" }, group);
      svg("rect", { x: 4, y: boxHeight(n) - 4, height: 2.5, width: Math.max(1, (width - 8) * tree.samples[n] / rootSamples),
                    "class": "te-samples" }, group);
      lines[n].forEach(function (line, i) {
        var text = svg("text", { x: width / 2, y: 15 + i * lineHeight, "text-anchor": "middle",
                                 "class": i === 0 ? "te-head" : "te-line" }, group);
        text.textContent = line;
      });
      group.addEventListener("click", function () { self.clicked(n); });
      group.addEventListener("keydown", function (event) {
        if (event.key === "Enter" || event.key === " ") { event.preventDefault(); self.clicked(n); }
      });
      if (leaf) { group.addEventListener("mouseenter", function () { self.explainLeaf(n); }); }
    });
  };

  TreeExplorer.prototype.clicked = function (n) {
    var info = this.info;
    if (info.isLeaf(n)) { this.selected = n; this.render(); this.explainLeaf(n); return; }
    if (this.folded[n]) { delete this.folded[n]; } else { this.folded[n] = true; }
    this.render();
    var tree = info.tree, split = info.split(n);
    this.detail.innerHTML = "";
    tag("b", {}, this.detail, "node " + n + ": " + split.name + " " + split.text);
    tag("span", {}, this.detail, " · " + count(tree.samples[tree.left[n]]) + " of " + count(tree.samples[n]) +
        " training samples go left (yes), " + count(tree.samples[tree.right[n]]) + " right (no); " +
        (this.folded[n] ? "folded: " + info.leavesUnder(n) + " leaves below." : "unfolded."));
  };

  TreeExplorer.prototype.explainLeaf = function (n) {
    var info = this.info, tree = info.tree, action = tree.outputs[this.output], model = info.leafModel(n, this.output);
    var detail = this.detail;
    detail.innerHTML = "";
    tag("b", {}, detail, TREES[this.label].title + " · leaf " + n);
    tag("span", {}, detail, " · " + count(tree.samples[n]) + " of " + count(tree.samples[0]) + " training samples");
    var path = tag("div", { "class": "te-path" }, detail, "Path: ");
    var steps = info.path(n);
    if (!steps.length) { path.textContent += "the tree is a single leaf"; }
    steps.forEach(function (step, i) {
      var split = info.split(step[0]);
      tag("span", { "class": "te-step" }, path, (i ? " → " : "") + split.name + " " +
          (step[1] ? split.text : split.text.replace("≤", ">")));
    });
    tag("div", { "class": "te-equation" }, detail, equationText(model, action));
    tag("div", { "class": "te-note" }, detail, "Raw units; the action is " + physicalNote(action) + ".");
    var rows = model.coef.map(function (c, j) { return [j, c]; }).filter(function (pair) { return pair[1] !== 0; });
    if (rows.length) {
      var table = tag("table", { "class": "te-terms" }, detail);
      var head = tag("tr", {}, table);
      ["state", "coefficient", "per"].forEach(function (h) { tag("th", {}, head, h); });
      rows.forEach(function (pair) {
        var row = tag("tr", {}, table);
        tag("td", {}, row, stateName(pair[0]));
        tag("td", {}, row, num(pair[1]));
        tag("td", {}, row, stateUnit(pair[0]) || "(flag)");
      });
    }
  };

  /* ---- scenarios ---- */

  function hullPoints(x, y, psi) {
    var cos = Math.cos(psi), sin = Math.sin(psi);
    return META.hull.map(function (corner) {
      var north = x + cos * corner[0] - sin * corner[1], east = y + sin * corner[0] + cos * corner[1];
      return east.toFixed(2) + "," + (-north).toFixed(2);
    }).join(" ");
  }

  function ScenarioView(root, explorer) {
    var self = this;
    this.root = root;
    this.explorer = explorer;
    this.s = DATA.scenarios[root.getAttribute("data-scenario")];
    this.plot = document.getElementById(root.getAttribute("data-plot"));
    this.slider = root.querySelector(".sc-slider");
    this.label = root.querySelector(".sc-time");
    this.infos = {};
    Object.keys(this.s.trees).forEach(function (action) {
      self.infos[action] = new TreeInfo(TREES[self.s.trees[action].tree]);
    });
    this.drawHarbour(root.querySelector(".sc-harbour"));
    this.buildSide(root.querySelector(".sc-side"));
    this.slider.addEventListener("input", function () { self.set(Number(self.slider.value)); });
    var play = root.querySelector(".sc-play");
    play.addEventListener("click", function () {
      if (self.timer) { clearInterval(self.timer); self.timer = null; play.innerHTML = "&#9654;"; return; }
      if (Number(self.slider.value) >= self.s.t.length - 1) { self.slider.value = 0; }
      play.innerHTML = "&#10074;&#10074;";
      self.timer = setInterval(function () {
        var k = Number(self.slider.value) + 1;
        if (k >= self.s.t.length) { clearInterval(self.timer); self.timer = null; play.innerHTML = "&#9654;"; return; }
        self.slider.value = k; self.set(k);
      }, 60);
    });
    var linked = function () {  // once plotly has drawn the action panels (plots.js draws them near the screen)
      self.plot.on("plotly_click", function (event) {
        if (!event.points.length) { return; }
        var k = self.s.t.indexOf(Math.round(event.points[0].x));
        if (k >= 0) { self.slider.value = k; self.set(k); }
      });
      self.set(Number(self.slider.value));
    };
    if (this.plot) {
      if (this.plot.getAttribute("data-drawn") === "yes") { linked(); } else {
        this.plot.addEventListener("dockxai:plotted", linked);
      }
    }
    this.set(0);
  }

  ScenarioView.prototype.drawHarbour = function (holder) {
    var s = this.s, water = META.water, margin = 30;
    var easts = water.map(function (c) { return c[1]; }), norths = water.map(function (c) { return c[0]; });
    var west = Math.min.apply(null, easts) - margin, east = Math.max.apply(null, easts) + margin;
    var south = Math.min.apply(null, norths) - margin, north = Math.max.apply(null, norths) + margin;
    var whole = [west, -north, east - west, north - south];
    var near = this.trajectoryBox(whole);
    var drawing = svg("svg", { viewBox: near.join(" "), "class": "sc-map",
                               role: "img", "aria-label": "trajectory in the harbour (east right, north up)" }, holder);
    var toggle = tag("label", { "class": "sc-zoom" }, holder);
    var box = tag("input", { type: "checkbox" }, toggle);
    toggle.appendChild(document.createTextNode(" whole harbour"));
    var scale = null;
    var show = function (view) {
      drawing.setAttribute("viewBox", view.join(" "));
      if (scale) { drawing.removeChild(scale); }
      var metres = view[2] > 400 ? 100 : 50, x0 = view[0] + 0.05 * view[2], y0 = view[1] + 0.96 * view[3];
      scale = svg("g", { "class": "sc-scale" }, drawing);
      svg("line", { x1: x0, y1: y0, x2: x0 + metres, y2: y0, "stroke-width": view[2] / 150 }, scale);
      svg("text", { x: x0 + metres / 2, y: y0 - view[3] / 80, "text-anchor": "middle", "font-size": view[2] / 22 },
          scale).textContent = metres + " m";
    };
    box.addEventListener("change", function () { show(box.checked ? whole : near); });
    svg("rect", { x: west, y: -north, width: east - west, height: north - south, "class": "sc-land" }, drawing);
    svg("polygon", { points: water.map(function (c) { return c[1] + "," + (-c[0]); }).join(" "), "class": "sc-water" },
        drawing);
    svg("line", { x1: water[0][1], y1: -water[0][0], x2: water[1][1], y2: -water[1][0], "class": "sc-quay" }, drawing);
    svg("polygon", { points: hullPoints(META.berth[0], META.berth[1], META.berth[2]), "class": "sc-berth" }, drawing);
    var all = s.x.map(function (x, k) { return s.y[k] + "," + (-x); });
    for (var k = 0; k < s.t.length; k += 60) {
      svg("polygon", { points: hullPoints(s.x[k], s.y[k], s.psi[k]), "class": "sc-ghost" }, drawing);
    }
    svg("polyline", { points: all.join(" "), "class": "sc-path" }, drawing);
    this.all = all;
    this.sailed = svg("polyline", { points: all[0], "class": "sc-sailed" }, drawing);
    this.hull = svg("polygon", { points: hullPoints(s.x[0], s.y[0], s.psi[0]), "class": "sc-hull" }, drawing);
    show(near);
  };

  ScenarioView.prototype.trajectoryBox = function (whole) {  // [x, y, width, height] around the track and the berth
    var s = this.s, reach = 60, least = 320;
    var easts = s.y.concat([META.berth[1]]), norths = s.x.concat([META.berth[0]]);
    var west = Math.min.apply(null, easts) - reach, east = Math.max.apply(null, easts) + reach;
    var south = Math.min.apply(null, norths) - reach, north = Math.max.apply(null, norths) + reach;
    var grow = function (low, high) {
      var missing = Math.max(0, least - (high - low)) / 2;
      return [low - missing, high + missing];
    };
    var x = grow(west, east), y = grow(south, north);
    var left = Math.max(whole[0], x[0]), top = Math.max(whole[1], -y[1]);
    var right = Math.min(whole[0] + whole[2], x[1]), bottom = Math.min(whole[1] + whole[3], -y[0]);
    return [left, top, right - left, bottom - top];
  };

  ScenarioView.prototype.buildSide = function (side) {
    var self = this, s = this.s;
    var outcome = s.collided ? "collided" : s.docked ? "docked" : "neither docked nor collided";
    tag("div", { "class": "sc-outcome" }, side, s.name + ": " + outcome + " after " + s.t[s.t.length - 1] + " s");
    var tables = tag("div", { "class": "sc-tables" }, side);
    var states = tag("table", { "class": "sc-states" }, tables);
    tag("caption", {}, states, "States");
    this.stateCells = META.states.map(function (name, j) {
      var row = tag("tr", {}, states);
      tag("th", {}, row, name);
      var cell = tag("td", {}, row);
      tag("td", { "class": "unit" }, row, stateUnit(j));
      return cell;
    });
    var actions = tag("table", { "class": "sc-actions" }, tables);
    tag("caption", {}, actions, "Actions");
    var head = tag("tr", {}, actions);
    var agentOnly = s.name === "agent";
    (agentOnly ? ["", "agent", ""] : ["", "driven by", "controller", "agent", "difference", ""]).forEach(function (h) {
      tag("th", {}, head, h);
    });
    this.actionCells = META.actions.map(function (action, j) {
      var row = tag("tr", {}, actions);
      tag("th", {}, row, action);
      var cells = {};
      if (!agentOnly) {
        tag("td", { "class": "by" }, row, s.trees[action] ? s.trees[action].tree : "agent");
        cells.controller = tag("td", {}, row);
      }
      cells.agent = tag("td", {}, row);
      if (!agentOnly) { cells.difference = tag("td", {}, row); }
      tag("td", { "class": "unit" }, row, META.action_units[j]);
      return cells;
    });
    this.leaves = tag("div", { "class": "sc-leaves" }, side);
    if (!Object.keys(s.trees).length) {
      tag("p", { "class": "sc-note" }, this.leaves, agentOnly ? "The agent drives every action: no tree, no leaf."
        : "No tree with linear leaves drives an action of this configuration.");
    }
    this.leafBlocks = {};
    Object.keys(s.trees).forEach(function (action) {
      var block = tag("div", { "class": "sc-leaf" }, self.leaves);
      if (self.explorer) {
        tag("button", { type: "button", "class": "sc-go" }, block, "show in the tree explorer")
          .addEventListener("click", function () { self.showInExplorer(action); });
      }
      self.leafBlocks[action] = { title: tag("div", { "class": "sc-leaf-title" }, block),
                                  path: tag("div", { "class": "sc-leaf-path" }, block),
                                  sum: tag("div", { "class": "sc-leaf-sum" }, block) };
    });
  };

  ScenarioView.prototype.showInExplorer = function (action) {
    var k = Number(this.slider.value), entry = this.s.trees[action];
    if (this.explorer.select(entry.tree, entry.output)) {
      this.explorer.reveal(entry.leaf[k]);
      this.explorer.root.scrollIntoView({ behavior: "smooth", block: "start" });
    }
  };

  ScenarioView.prototype.set = function (k) {
    var self = this, s = this.s, state = s.states[k];
    this.hull.setAttribute("points", hullPoints(s.x[k], s.y[k], s.psi[k]));
    this.sailed.setAttribute("points", this.all.slice(0, k + 1).join(" "));
    this.label.textContent = "t = " + s.t[k] + " s of " + s.t[s.t.length - 1] + " s · x = " + num(s.x[k], 5) +
      " m, y = " + num(s.y[k], 5) + " m, ψ = " + num(s.psi[k], 3) + " rad";
    this.stateCells.forEach(function (cell, j) { cell.textContent = num(state[j]); });
    META.actions.forEach(function (action, j) {
      var cells = self.actionCells[j], agent = s.agent[action][k], mine = s.controller[action][k];
      cells.agent.textContent = num(agent);
      if (cells.controller) {
        cells.controller.textContent = num(mine);
        cells.difference.textContent = mine === null || agent === null ? "–" : (mine - agent >= 0 ? "+" : "") +
          num(mine - agent);
      }
    });
    Object.keys(s.trees).forEach(function (action) { self.showLeaf(action, k, state); });
    if (this.plot && window.Plotly && this.plot.getAttribute("data-drawn") === "yes") {
      var update = {};
      (this.plot.layout.shapes || []).forEach(function (shape, i) {
        update["shapes[" + i + "].x0"] = s.t[k]; update["shapes[" + i + "].x1"] = s.t[k];
      });
      window.Plotly.relayout(this.plot, update);
    }
  };

  ScenarioView.prototype.showLeaf = function (action, k, state) {
    var entry = this.s.trees[action], info = this.infos[action], tree = info.tree, leaf = entry.leaf[k];
    var block = this.leafBlocks[action], model = info.leafModel(leaf, entry.output);
    block.title.textContent = action + " ← " + TREES[entry.tree].title + " · leaf " + leaf + " (" +
      count(tree.samples[leaf]) + " training samples)";
    block.path.textContent = info.path(leaf).map(function (step) {
      var f = tree.feature[step[0]];
      return stateName(f) + " = " + num(state[f]) + unitText(stateUnit(f)) + (step[1] ? " ≤ " : " > ") +
        num(tree.threshold[step[0]]);
    }).join(" → ") || "a single leaf";
    var total = model.intercept, text = num(model.intercept) + " (intercept)";
    model.coef.forEach(function (c, j) {
      if (!c) { return; }
      var term = c * state[j];
      total += term;
      text += (term < 0 ? " − " : " + ") + num(Math.abs(term), 3) + " (" + stateName(j) + ")";
    });
    var bounds = TREES[entry.tree].bounds || [-1, 1];  // an ORT's clip to its training targets, then the simulator's
    var j = META.actions.indexOf(action), clipped = Math.max(-1, bounds[0], Math.min(1, bounds[1], total));
    var physical = Math.max(META.low[j], Math.min(META.high[j], clipped * META.scale[j] + META.offset[j]));
    var finalState = this.s.controller[action][k] === null;
    block.sum.textContent = action + " = " + text + " = " + num(total) + (total !== clipped ? " → clipped " + num(clipped) : "") +
      " → " + num(physical) + " " + META.action_units[j] + (finalState ? " (the final state: no action taken)" : "");
  };

  function start() {
    var node = document.querySelector(".tree-explorer"), explorer = node ? new TreeExplorer(node) : null;
    window.dockxaiExplorer = explorer;
    Array.prototype.forEach.call(document.querySelectorAll(".scenario-view"), function (root) {
      root.dockxaiView = new ScenarioView(root, explorer);
    });
  }

  if (document.readyState === "loading") { document.addEventListener("DOMContentLoaded", start); } else { start(); }
})();
