// pbvi-bench leaderboard site: sort a table by a clicked header, filter rows by protocol and policy.
// Plain JavaScript, no dependency; the pages work without it (the tables are then unsorted and unfiltered).
(function () {
  "use strict";

  function sortKey(cell) {
    var value = cell.getAttribute("data-sort");
    if (value === null) {
      value = cell.textContent.trim();
    }
    return value === "\u2013" ? "" : value;
  }

  function compare(a, b, ascending) {
    // empty cells last in either direction; numbers by value, other text alphabetically
    if (a === "" || b === "") {
      return a === b ? 0 : (a === "" ? 1 : -1);
    }
    var x = Number(a), y = Number(b);
    var order = (!isNaN(x) && !isNaN(y)) ? (x - y) : a.localeCompare(b);
    return ascending ? order : -order;
  }

  function makeSortable(table) {
    var headers = table.tHead.rows[0].cells;
    Array.prototype.forEach.call(headers, function (header, column) {
      var button = header.querySelector("button");
      if (!button) {
        return;
      }
      button.addEventListener("click", function () {
        var ascending = header.getAttribute("aria-sort") !== "ascending";
        Array.prototype.forEach.call(headers, function (other) {
          other.setAttribute("aria-sort", "none");
        });
        header.setAttribute("aria-sort", ascending ? "ascending" : "descending");
        var body = table.tBodies[0];
        var rows = Array.prototype.slice.call(body.rows);
        rows.forEach(function (row, index) {
          row.setAttribute("data-position", String(index));
        });
        rows.sort(function (r, s) {
          return compare(sortKey(r.cells[column]), sortKey(s.cells[column]), ascending) ||
            (Number(r.getAttribute("data-position")) - Number(s.getAttribute("data-position")));
        });
        rows.forEach(function (row) {
          body.appendChild(row);
        });
      });
    });
  }

  function applyFilters(tableId) {
    var table = document.getElementById(tableId);
    if (!table) {
      return;
    }
    var selects = document.querySelectorAll('select[data-filter][data-table="' + tableId + '"]');
    var rows = table.tBodies[0].rows;
    var shown = 0;
    Array.prototype.forEach.call(rows, function (row) {
      var visible = Array.prototype.every.call(selects, function (select) {
        return select.value === "" || row.getAttribute("data-" + select.getAttribute("data-filter")) === select.value;
      });
      row.hidden = !visible;
      shown += visible ? 1 : 0;
    });
    var status = document.querySelector('.shown[data-for="' + tableId + '"]');
    if (status) {
      status.textContent = shown + " of " + rows.length + " rows shown";
    }
  }

  document.querySelectorAll("table.sortable").forEach(makeSortable);
  document.querySelectorAll("select[data-filter]").forEach(function (select) {
    var tableId = select.getAttribute("data-table");
    select.addEventListener("change", function () {
      applyFilters(tableId);
    });
    applyFilters(tableId);
  });
}());
