// The labeling page: shows one query's two clips in step and sends the person's answer.
// Plain JS, no build step. Every API call carries the token from this page's own URL.
"use strict";

(() => {
  const TOKEN = new URLSearchParams(window.location.search).get("token") || "";
  const NAME_KEY = "gapref.labeler";
  // How often to ask again while nothing is pending or its clips are rendering: often
  // enough that a pair plays within a quarter second of its clips existing (a local call).
  const POLL_MS = 250;
  const RETRY_MS = 2000; // how often to try again after a failed call or a clip that failed
  const STATUS_MS = 5000; // how often to refresh the progress line while a query is shown
  const MAX_SECONDS = 3600; // the API's limit; a page left open longer is not labeling time
  const KEY_CHOICES = {
    ArrowLeft: "left",
    ArrowRight: "right",
    ArrowDown: "equal",
    "=": "equal",
    x: "incomparable",
    X: "incomparable",
  };

  const $ = (id) => document.getElementById(id);
  const videos = [$("video-a"), $("video-b")];
  const choiceButtons = Array.from(document.querySelectorAll("button[data-choice]"));

  let labeler = window.localStorage.getItem(NAME_KEY) || "";
  let current = null; // the /api/next answer on screen, or null
  let ready = [false, false]; // each clip has fired canplay
  let starting = false; // both clips were told to start
  let startedAt = null; // performance.now() when both first played together
  let busy = false; // an answer or undo is in flight
  let pollTimer = null;
  let loadFailed = false;
  const answeredHere = []; // query ids this page answered, newest last (for undo)

  class ApiError extends Error {
    constructor(status, detail) {
      super(detail);
      this.status = status;
    }
  }

  async function api(path, body) {
    const options = { headers: { "X-Gapref-Token": TOKEN }, cache: "no-store" };
    if (body !== undefined) {
      options.method = "POST";
      options.headers["Content-Type"] = "application/json";
      options.body = JSON.stringify(body);
    }
    let response;
    try {
      response = await fetch(path, options);
    } catch (err) {
      throw new ApiError(0, "The labeling server cannot be reached; is gapref still running?");
    }
    let data = null;
    try {
      data = await response.json();
    } catch (err) {
      data = null;
    }
    if (!response.ok) {
      const detail =
        data && typeof data.detail === "string"
          ? data.detail
          : `the server answered ${response.status} ${response.statusText}`;
      throw new ApiError(response.status, detail);
    }
    return data;
  }

  const NOT_STARTED = "the clips have not started yet: answer once both play (click one to start them).";

  function capitalised(text) {
    return text ? text.charAt(0).toUpperCase() + text.slice(1) : "";
  }

  function showMessage(text, kind = "error") {
    const line = $("message");
    line.textContent = capitalised(text);
    line.className = text ? `message ${kind}` : "message";
  }

  function formatSeconds(total) {
    const seconds = Math.max(0, Math.round(total));
    return `${Math.floor(seconds / 60)}:${String(seconds % 60).padStart(2, "0")}`;
  }

  function formatCount(n) {
    return n.toLocaleString("en-US");
  }

  function showStats(data) {
    $("task").textContent = data.task || "";
    const status = data.status || {};
    const needed = Number.isFinite(status.needed) ? status.needed : data.pending;
    $("needed").textContent = Number.isFinite(needed) ? String(needed) : "unknown";
    $("time-spent").textContent = formatSeconds(data.human_seconds || 0);
    if (data.yours) {
      // Only /api/next knows who asks; /api/status leaves the last figure in place.
      const median = data.yours.median_seconds;
      $("yours").textContent =
        formatCount(data.yours.answers) +
        (Number.isFinite(median) ? ` · ${median.toFixed(1)} s each (median)` : "");
    }
    let training = typeof status.phase === "string" && status.phase ? status.phase : "unknown";
    if (Number.isFinite(status.env_step)) {
      training += ` · env step ${formatCount(status.env_step)}`;
      if (Number.isFinite(status.steps)) training += ` / ${formatCount(status.steps)}`;
    }
    if (Number.isFinite(status.round)) training += ` · round ${status.round}`;
    $("training").textContent = training;
  }

  function updateButtons() {
    const canAnswer = current !== null && startedAt !== null && !busy;
    choiceButtons.forEach((button) => {
      button.disabled = !canAnswer;
    });
    $("undo").disabled = busy || answeredHere.length === 0;
  }

  // ---- the two clips, kept in step ---------------------------------------------------------

  function clearClips() {
    videos.forEach((video) => {
      video.pause();
      video.removeAttribute("src");
      video.load();
    });
    current = null;
    ready = [false, false];
    starting = false;
    startedAt = null;
  }

  function playBoth() {
    videos.forEach((video) => {
      video.pause();
      video.currentTime = 0;
    });
    return Promise.all(videos.map((video) => video.play()));
  }

  function startTogether() {
    const query = current;
    starting = true;
    playBoth()
      .then(() => {
        if (query !== current || startedAt !== null) return;
        startedAt = performance.now();
        if ($("message").textContent === capitalised(NOT_STARTED)) showMessage("");
        updateButtons();
      })
      .catch((err) => {
        if (query !== current || err.name === "AbortError") return; // a newer query took over
        showMessage(`the clips did not start (${err.message}); click a clip to play them.`);
      });
  }

  videos.forEach((video, index) => {
    video.addEventListener("canplay", () => {
      if (current === null) return;
      ready[index] = true;
      if (ready[0] && ready[1] && !starting) startTogether();
    });
    // No loop attribute: when both have ended they restart together, so they never drift.
    video.addEventListener("ended", () => {
      if (current !== null && videos.every((v) => v.ended)) playBoth().catch(() => {});
    });
    video.addEventListener("error", () => {
      if (current === null || !video.getAttribute("src")) return;
      const side = index === 0 ? "a" : "b";
      showMessage(`clip ${side} of query ${current.query_id} could not be loaded; retrying.`);
      clearClips();
      updateButtons();
      pollTimer = window.setTimeout(loadNext, RETRY_MS);
    });
  });

  $("clips").addEventListener("click", () => {
    if (current !== null && ready[0] && ready[1]) startTogether();
  });

  // ---- queries and answers -------------------------------------------------------------------

  function showWaiting(text) {
    if (current !== null) clearClips();
    $("clips").hidden = true;
    $("second-look").hidden = true;
    $("waiting").hidden = false;
    $("waiting").textContent = text;
    updateButtons();
  }

  function showQuery(data) {
    clearClips();
    current = data;
    $("waiting").hidden = true;
    $("clips").hidden = false;
    $("second-look").hidden = !data.second_opinion;
    videos[0].src = data.clip_a;
    videos[1].src = data.clip_b;
    updateButtons();
  }

  async function loadNext() {
    window.clearTimeout(pollTimer);
    let data;
    try {
      data = await api(`/api/next?labeler=${encodeURIComponent(labeler)}`);
    } catch (err) {
      loadFailed = true;
      showMessage(err.message);
      pollTimer = window.setTimeout(loadNext, RETRY_MS);
      return;
    }
    if (loadFailed) showMessage("");
    loadFailed = false;
    showStats(data);
    if (data.query_id === null) {
      showWaiting("Waiting for the trainer…");
    } else if (!data.clips_ready) {
      showWaiting("Waiting for the trainer to render the clips…");
    } else {
      if (current === null || current.query_id !== data.query_id) showQuery(data);
      return;
    }
    pollTimer = window.setTimeout(loadNext, POLL_MS);
  }

  async function sendAnswer(choice) {
    if (busy || current === null) return;
    if (startedAt === null) {
      // An answer is timed from the clips' start, and one given before it saw nothing.
      showMessage(NOT_STARTED, "info");
      return;
    }
    const seconds = Math.min((performance.now() - startedAt) / 1000, MAX_SECONDS);
    const queryId = current.query_id;
    busy = true;
    updateButtons();
    try {
      await api("/api/answer", { query_id: queryId, choice, seconds, labeler });
      answeredHere.push(queryId);
      showMessage("");
    } catch (err) {
      // 409: someone (another tab) answered it first; 404: it is gone. Either way, move on.
      if (err.status !== 409 && err.status !== 404) {
        busy = false;
        showMessage(err.message);
        updateButtons();
        return;
      }
      showMessage(err.message, "info");
    }
    busy = false;
    clearClips();
    await loadNext();
  }

  async function undoLast() {
    if (busy) return;
    const queryId = answeredHere[answeredHere.length - 1];
    if (queryId === undefined) {
      showMessage("there is no answer of yours to undo yet.", "info");
      return;
    }
    busy = true;
    updateButtons();
    try {
      await api("/api/undo", { query_id: queryId, labeler });
      answeredHere.pop();
      showMessage(`query ${queryId} is open again: answer it once more.`, "info");
    } catch (err) {
      if (err.status === 409 || err.status === 404) answeredHere.pop(); // nothing left to undo
      busy = false;
      showMessage(err.message);
      updateButtons();
      return;
    }
    busy = false;
    clearClips();
    await loadNext(); // the reopened query is leased to this person: it comes next
  }

  async function refreshStatus() {
    if (current === null) return; // while waiting, loadNext's polls refresh it
    try {
      showStats(await api("/api/status"));
    } catch (err) {
      showMessage(err.message);
    }
  }

  choiceButtons.forEach((button) => {
    button.addEventListener("click", () => sendAnswer(button.dataset.choice));
  });
  $("undo").addEventListener("click", undoLast);

  document.addEventListener("keydown", (event) => {
    if (event.ctrlKey || event.metaKey || event.altKey) return;
    if (event.target instanceof HTMLInputElement || $("labeling").hidden) return;
    const choice = KEY_CHOICES[event.key];
    if (choice) {
      event.preventDefault();
      if (!event.repeat) sendAnswer(choice);
    } else if (event.key === "u" || event.key === "U") {
      event.preventDefault();
      if (!event.repeat) undoLast();
    }
  });

  // ---- the person's name, asked once -----------------------------------------------------------

  function askName() {
    window.clearTimeout(pollTimer);
    clearClips();
    $("labeling").hidden = true;
    $("name-form").hidden = false;
    $("name-input").value = labeler;
    $("name-input").focus();
  }

  function startLabeling() {
    $("name-form").hidden = true;
    $("labeling").hidden = false;
    $("labeler-name").textContent = labeler;
    updateButtons();
    loadNext();
  }

  $("name-form").addEventListener("submit", (event) => {
    event.preventDefault();
    const name = $("name-input").value.trim();
    if (!name) {
      showMessage("please type your name; it is stored with each answer.");
      return;
    }
    labeler = name.slice(0, 100);
    window.localStorage.setItem(NAME_KEY, labeler);
    showMessage("");
    startLabeling();
  });
  $("change-name").addEventListener("click", askName);

  if (!TOKEN) {
    showMessage("this page needs its token: open the URL that gapref printed (it ends with ?token=...).");
    return;
  }
  window.setInterval(refreshStatus, STATUS_MS);
  if (labeler) startLabeling();
  else askName();
})();
