"""The paper's metrics and tables: region inference, text / image localization, topometric map."""
